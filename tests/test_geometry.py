"""Camera and gripper-rotation math against hand-worked values and MuJoCo's renderer."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax import geometry
from crayon_jax.types import Camera, tree_index


def _identity_camera():
    return Camera(K=geometry.intrinsics(), world_from_cam=jnp.eye(4))


def test_intrinsics_hand_worked():
    # f = 168 / tan(17.5 deg) = 168 / 0.315299 = 532.83 px; principal point (168, 168).
    K = np.asarray(geometry.intrinsics())
    np.testing.assert_allclose(K[0, 0], 532.8281, atol=1e-3)
    np.testing.assert_allclose(K[1, 1], K[0, 0])
    np.testing.assert_allclose(K[:2, 2], [168.0, 168.0])


def test_project_hand_worked():
    cam = _identity_camera()
    # On the optical axis: the image centre, depth 2.
    rc, z = geometry.project(jnp.array([0.0, 0.0, 2.0]), cam)
    np.testing.assert_allclose(rc, [168.0, 168.0], atol=1e-4)
    np.testing.assert_allclose(z, 2.0)
    # (0.1, 0.2, 2): col = 532.83 * 0.05 + 168 = 194.64; row = 532.83 * 0.1 + 168 = 221.28.
    rc, _ = geometry.project(jnp.array([0.1, 0.2, 2.0]), cam)
    np.testing.assert_allclose(rc, [221.283, 194.641], atol=1e-2)


def test_look_at_axes():
    # From (-5, 0, 0) looking at the origin: forward +x, right = forward x up = -y, down = -z.
    pose = np.asarray(geometry.look_at(jnp.array([-5.0, 0, 0]), jnp.zeros(3)))
    np.testing.assert_allclose(pose[:3, 2], [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(pose[:3, 0], [0, -1, 0], atol=1e-6)
    np.testing.assert_allclose(pose[:3, 1], [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(pose[:3, 3], [-5, 0, 0])


def test_spherical_eye_front_is_minus_x():
    eye = np.asarray(geometry.spherical_eye(jnp.array(5.0), jnp.array(0.0), jnp.array(0.0)))
    np.testing.assert_allclose(eye, [-5, 0, 0], atol=1e-6)
    eye = np.asarray(geometry.spherical_eye(jnp.array(2.0), jnp.array(0.0), jnp.pi / 2))
    np.testing.assert_allclose(eye, [0, 0, 2], atol=1e-6)


def test_project_unproject_roundtrip_batched():
    key = jax.random.PRNGKey(0)
    cams = jax.vmap(lambda k: geometry.sample_camera(k, 1.0))(jax.random.split(key, 16))
    pts = jax.random.uniform(key, (16, 3), minval=-0.5, maxval=0.5)
    rc, depth = geometry.project(pts, cams)
    back = geometry.unproject(rc, depth, cams)
    np.testing.assert_allclose(back, pts, atol=1e-4)
    # batched == stacked singles
    single = jnp.stack([geometry.project(pts[i], tree_index(cams, i))[0] for i in range(16)])
    np.testing.assert_allclose(rc, single, atol=1e-4)


def test_sample_camera_ranges():
    cams = jax.vmap(lambda k: geometry.sample_camera(k, 0.8))(
        jax.random.split(jax.random.PRNGKey(3), 256))
    eye = np.asarray(cams.world_from_cam[:, :3, 3])
    dist = np.linalg.norm(eye, axis=1)
    assert dist.min() >= 4.5 * 0.8 - 1e-4 and dist.max() <= 5.5 * 0.8 + 1e-4
    elev = np.degrees(np.arcsin(eye[:, 2] / dist))
    assert elev.min() >= 30 - 1e-3 and elev.max() <= 60 + 1e-3
    azim = np.degrees(np.arctan2(eye[:, 1], -eye[:, 0]))  # relative to the -x front
    assert np.abs(azim).max() <= 45 + 1e-3


def test_gripper_rotation_orthonormal_and_degenerate():
    z = jnp.array([[0.0, 0.0, 2.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0], [jnp.nan, 0, 1]])
    y = jnp.array([[0.3, 1.0, 0.5], [0.0, 0.0, 1.0], [0.0, 0.0, 3.0], [0.0, 1.0, 0.0]])
    rot, ok = geometry.gripper_rotation(z, y)
    np.testing.assert_array_equal(ok, [True, True, False, False])
    for i in range(2):
        r = np.asarray(rot[i])
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-6)
        np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-6)
        np.testing.assert_allclose(r[:, 2], np.asarray(z[i]) / np.linalg.norm(z[i]), atol=1e-6)
    # y = (0.3, 1, 0.5) minus its z part -> (0.3, 1, 0) / |.|
    np.testing.assert_allclose(rot[0][:, 1], np.array([0.3, 1.0, 0.0]) / np.hypot(0.3, 1.0),
                               atol=1e-6)


def test_cam_to_mujoco_quat_roundtrip():
    pose = geometry.look_at(jnp.array([-4.0, 1.0, 3.0]), jnp.zeros(3))
    q = np.asarray(geometry.cam_to_mujoco_quat(pose))
    import mujoco

    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q)
    np.testing.assert_allclose(mat.reshape(3, 3), np.asarray(pose[:3, :3]) * [1, -1, -1],
                               atol=1e-6)


@pytest.mark.skipif(os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"),
                    reason="needs MUJOCO_GL=egl (apt libegl1 libgl1); .ci/run sets it")
def test_projection_matches_mujoco_renderer():
    import mujoco

    # An emissive sphere renders uniformly red, so its pixel centroid is its projected centre.
    xml = """<mujoco><visual><global offwidth="336" offheight="336"/></visual>
      <asset><material name="glow" rgba="1 0 0 1" emission="1" specular="0"/></asset><worldbody>
      <light pos="0 0 5" dir="0 0 -1"/>
      <geom name="s" pos="0.12 -0.08 0.1" size="0.02" material="glow" contype="0"
            conaffinity="0"/>
      <camera name="c" pos="0 0 0" fovy="35"/></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    pose = geometry.look_at(jnp.array([-1.2, 0.5, 0.9]), jnp.zeros(3))
    m.cam_pos[0] = np.asarray(pose[:3, 3])
    m.cam_quat[0] = np.asarray(geometry.cam_to_mujoco_quat(pose))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    with mujoco.Renderer(m, 336, 336) as r:
        r.update_scene(d, camera="c")
        img = r.render()
    red = (img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)
    assert red.sum() > 20
    rows, cols = np.nonzero(red)
    centroid = np.array([rows.mean() + 0.5, cols.mean() + 0.5])
    cam = Camera(K=geometry.intrinsics(), world_from_cam=pose)
    rc, _ = geometry.project(jnp.array([0.12, -0.08, 0.1]), cam)
    # a sphere's image centroid is within a fraction of a pixel of its projected centre
    np.testing.assert_allclose(centroid, np.asarray(rc), atol=0.75)
