"""The trial plan (PROTOCOL.md §2), shared by the MJX and native backends: one Trial -> hand
targets, the open-loop control sequence, the initial state and the suction weld.

``rollout.make_rollout_fn`` (MJX) and ``native.make_native_rollout_fn`` (``mujoco.rollout``)
both run ``initial_qpos`` + ``control_sequence`` of ``make_plan``, so they simulate the same
trial; ``validate_trials`` is their shared host-side shape check.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from crayon_jax import geometry
from crayon_jax.sim import hand as hand_lib
from crayon_jax.sim.config import SimConfig
from crayon_jax.sim.scene import Scene
from crayon_jax.types import Trial

PARK = np.array([-3.0, 0.0, 2.0])  # where the hand waits when a trial's pose is unusable




@struct.dataclass
class Plan:
    """Host-independent trial plan derived from a Trial.

    Attributes:
      rot: gripper rotation ``[3, 3]``; euler: hand hinge targets ``[3]``.
      contact: contact point P used ``[3]``.
      pre, grasp: hand origin at pre-contact and at contact depth ``[3]``.
      move: Cartesian move vector ``[3]`` (m); move_dir: its unit direction (scored).
      object_qpos: sanitized initial object joint values ``[n_obj_q]``.
      inputs_ok: False if the pose or joint values were non-finite or degenerate.
    """

    rot: jax.Array
    euler: jax.Array
    contact: jax.Array
    pre: jax.Array
    grasp: jax.Array
    move: jax.Array
    move_dir: jax.Array
    object_qpos: jax.Array
    inputs_ok: jax.Array


def make_plan(scene: Scene, sim: SimConfig, trial: Trial) -> Plan:
    """Derives hand targets from one (unbatched) trial.

    Args:
      scene: the compiled scene.
      sim: timing/geometry settings.
      trial: one trial (no batch axis).

    Returns:
      Plan.
    """
    pose = trial.pose
    rot, rot_ok = geometry.gripper_rotation(pose.up, pose.forward)
    m_raw = pose.move_dir
    m_ok = jnp.all(jnp.isfinite(m_raw)) & (jnp.linalg.norm(jnp.nan_to_num(m_raw)) > 1e-6)
    p_ok = jnp.all(jnp.isfinite(pose.contact))
    q_ok = jnp.all(jnp.isfinite(trial.object_qpos))
    ok = rot_ok & m_ok & p_ok & q_ok
    park = jnp.asarray(PARK) * scene.scale
    contact = jnp.where(ok, jnp.nan_to_num(pose.contact), park)
    move_dir = geometry.normalize(jnp.where(ok, jnp.nan_to_num(m_raw), jnp.array([0, 0, 1.0])))
    if sim.move_mode == "nearest_negative_axis":
        axes = -rot.T  # rows: -x, -y, -z of the gripper
        move_dir = axes[jnp.argmax(axes @ move_dir)]
    elif sim.move_mode != "direction":
        raise ValueError(f"unknown move_mode {sim.move_mode!r}; use 'direction' or "
                         "'nearest_negative_axis'")
    z = rot[:, 2]
    depth = scene.tip_offset - sim.suction_press if scene.suction else scene.grasp_offset
    q0 = jnp.asarray(scene.mj_model.qpos0)[scene.obj_qadr]
    return Plan(
        rot=rot,
        euler=hand_lib.euler_from_rot(rot),
        contact=contact,
        pre=contact - (sim.pre_contact if sim.pre_clearance is None
                       else scene.tip_offset + sim.pre_clearance) * z,
        grasp=contact - depth * z,
        move=sim.move_distance * scene.scale * move_dir,
        move_dir=move_dir,
        object_qpos=jnp.where(q_ok, jnp.nan_to_num(trial.object_qpos), q0),
        inputs_ok=ok,
    )


def smooth_step(t: jax.Array, start, steps: int) -> jax.Array:
    """Smooth-step ramp: 0 up to ``start``, ``u^2 (3 - 2u)`` with ``u = (t - start) / steps``,
    1 from ``start + steps`` on.

    Args:
      t: step indices ``[T]`` (float).
      start: first step of the ramp; steps: its length (> 0).

    Returns:
      ramp ``[T]`` in [0, 1] (e.g. t = start + steps / 2 gives 0.5).
    """
    u = jnp.clip((t - start) / steps, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def control_sequence(scene: Scene, sim: SimConfig, plan: Plan) -> jax.Array:
    """Open-loop actuator targets for every step of the trial.

    Phases: settle (hold at pre-contact), approach (linear to contact depth), grasp (fingers
    close over the first half), move (smooth-step along ``plan.move``), hold.

    Returns:
      ctrl ``[T, nu]``.
    """
    t = jnp.arange(sim.total_steps, dtype=jnp.float32)
    ta = sim.settle_steps
    tg = ta + sim.approach_steps
    tm = tg + sim.grasp_steps
    a_app = jnp.clip((t - ta) / sim.approach_steps, 0.0, 1.0)
    a_mov = smooth_step(t, tm, sim.move_steps)
    pos = plan.pre + a_app[:, None] * (plan.grasp - plan.pre) + a_mov[:, None] * plan.move
    if scene.suction:
        finger = jnp.zeros_like(t)
    else:
        close = jnp.clip((t - tg) / max(sim.grasp_steps // 2, 1), 0.0, 1.0)
        finger = scene.finger_open * (1.0 - close)
    nu = scene.mj_model.nu
    ctrl = jnp.zeros((sim.total_steps, nu))
    ctrl = ctrl.at[:, scene.hand_act[:3]].set(pos)
    ctrl = ctrl.at[:, scene.hand_act[3:]].set(jnp.broadcast_to(plan.euler, (t.shape[0], 3)))
    ctrl = ctrl.at[:, scene.finger_act].set(finger[:, None])
    return ctrl


def initial_qpos(scene: Scene, plan: Plan) -> jax.Array:
    """Full qpos at t=0: object joints from the trial, hand at pre-contact, fingers open."""
    qpos = jnp.asarray(scene.mj_model.qpos0)
    qpos = qpos.at[scene.obj_qadr].set(plan.object_qpos)
    qpos = qpos.at[scene.hand_qadr[:3]].set(plan.pre)
    qpos = qpos.at[scene.hand_qadr[3:]].set(plan.euler)
    finger = 0.0 if scene.suction else scene.finger_open
    return qpos.at[scene.finger_qadr].set(finger)


def _quat_mul(a, b):
    w1, x1, y1, z1 = a[0], a[1], a[2], a[3]
    w2, x2, y2, z2 = b[0], b[1], b[2], b[3]
    return jnp.stack([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def weld_data(hand_pos, hand_mat, hand_quat, body_pos, body_mat, body_quat, point):
    """Weld eq_data that holds hand and body in their current relative pose, anchored at point.

    Args:
      hand_pos/body_pos ``[3]``, hand_mat/body_mat ``[3, 3]``, hand_quat/body_quat ``[4]``:
        current poses of the hand (eq body1) and the object body (eq body2).
      point: world anchor ``[3]`` (the contact point).

    Returns:
      eq_data row ``[12]`` (MuJoCo 4 layout: anchor in body2, anchor in body1, relquat,
      torquescale, 1).
    """
    a2 = body_mat.T @ (point - body_pos)
    a1 = hand_mat.T @ (point - hand_pos)
    inv_h = hand_quat * jnp.array([1.0, -1.0, -1.0, -1.0])
    rel = _quat_mul(inv_h, body_quat)
    return jnp.concatenate([a2, a1, rel, jnp.ones(2)])


def validate_trials(scene: Scene, trials: Trial) -> int:
    """Checks a batched Trial's shapes on the host before it reaches jit.

    Args:
      scene: the scene the trials are for.
      trials: batched Trial.

    Returns:
      The batch size B.

    Raises:
      ValueError: a field has the wrong shape; the message names the field, the expected and
        the actual shape.
    """
    b = np.shape(trials.task_sign)
    if len(b) != 1:
        raise ValueError(f"Trial.task_sign must have shape [B], got {b}")
    n = b[0]
    expect = {
        "object_qpos": (trials.object_qpos, (n, scene.n_obj_q)),
        "pose.contact": (trials.pose.contact, (n, 3)),
        "pose.up": (trials.pose.up, (n, 3)),
        "pose.forward": (trials.pose.forward, (n, 3)),
        "pose.move_dir": (trials.pose.move_dir, (n, 3)),
        "valid": (trials.valid, (n,)),
        "camera.K": (trials.camera.K, (n, 3, 3)),
        "camera.world_from_cam": (trials.camera.world_from_cam, (n, 4, 4)),
    }
    for name, (value, shape) in expect.items():
        if tuple(np.shape(value)) != shape:
            raise ValueError(
                f"Trial.{name} has shape {tuple(np.shape(value))}, expected {shape} for scene "
                f"{scene.name} (batch {n}, {scene.n_obj_q} object joints "
                f"{scene.object_joint_names()})"
            )
    return n


def target_index(scene: Scene) -> int:
    """Index of the target joint among the object joints (``obj_qadr``)."""
    return int(np.nonzero(scene.obj_qadr == scene.target_qadr)[0][0])
