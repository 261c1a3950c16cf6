"""Hand joint chain: Euler targets reproduce the commanded rotation in MuJoCo's kinematics."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from crayon_jax import geometry
from crayon_jax.sim import fixtures, hand


def test_euler_roundtrip():
    key = jax.random.PRNGKey(0)
    z = jax.random.normal(key, (64, 3))
    y = jax.random.normal(jax.random.PRNGKey(1), (64, 3))
    rot, ok = geometry.gripper_rotation(z, y)
    assert bool(ok.all())
    back = hand.rot_from_euler(hand.euler_from_rot(rot))
    np.testing.assert_allclose(back, rot, atol=1e-5)


def test_mujoco_hand_frame_matches_commanded_rotation():
    fx = fixtures.make_fixture("chest")
    sc = fx.make_scene("lid_hinge")
    m = sc.mj_model
    d = mujoco.MjData(m)
    rot, _ = geometry.gripper_rotation(jnp.array([0.3, -0.5, -0.8]), jnp.array([1.0, 0.2, 0.0]))
    ang = np.asarray(hand.euler_from_rot(rot))
    d.qpos[sc.hand_qadr] = np.r_[0.1, -0.2, 0.7, ang]
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.xmat[sc.hand_body].reshape(3, 3), rot, atol=1e-6)
    np.testing.assert_allclose(d.xpos[sc.hand_body], [0.1, -0.2, 0.7], atol=1e-9)
    # the grasp offset d is read off the model: finger-pad centre along hand z, scale 1.2
    assert 0.10 < sc.grasp_offset < sc.tip_offset < 0.15
