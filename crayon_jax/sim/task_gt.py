"""Ground truth of the rotate and pull_push tasks' second key-frames, from the model's joint.

The first key-frame (contact pose, object state) is any primitive GT trial (fixture handles,
``samplers.gt_trial``; surface samples, ``partnet.surface_trial``); this module adds what the
task needs, computed from the target joint's world axis and anchor at the trial's initial
state (``mjx.kinematics``), as PROTOCOL.md §4 does for M.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax import geometry
from crayon_jax.sim.config import SimConfig
from crayon_jax.sim.plan import target_index
from crayon_jax.sim.samplers import joint_id, joint_move_dir, kinematics
from crayon_jax.sim.scene import Scene
from crayon_jax.sim.tasks import as_task_trials, check_task
from crayon_jax.types import Pose, RotationKeyFrame, TaskTrial, Trial

MAX_ANGLE = 0.4  # rad: the contact point of a 0.37 m door travels the primitive's 0.15 m
ROOM_FRAC = 0.8  # of the way to the joint limit in the task's sign, at most


def rotate_keyframe(scene: Scene, trial: Trial, max_angle: float = MAX_ANGLE,
                    room_frac: float = ROOM_FRAC) -> RotationKeyFrame:
    """GT rotation of one (unbatched) trial: about the target hinge, in the task's sign.

    axis = the hinge's world axis, pivot = its anchor, angle = task_sign * min(max_angle,
    room_frac * room), room = distance from the initial joint value to the limit the task
    turns toward (upper for task_sign +1, lower for -1). A hinge opens by a right-handed turn
    about its axis, so a positive angle opens.

    Raises:
      ValueError: the target joint is not a hinge (a slide joint has no rotation axis).
    """
    if scene.target_type != "hinge":
        raise ValueError(f"scene {scene.name}: rotate needs a revolute target joint, "
                         f"{scene.target_joint!r} is a {scene.target_type}")
    d = kinematics(scene, trial.object_qpos)
    jid = joint_id(scene, scene.target_qadr)
    q = trial.object_qpos[target_index(scene)]
    lo, hi = (float(v) for v in scene.target_range)
    room = jnp.where(trial.task_sign > 0, hi - q, q - lo)
    angle = trial.task_sign * jnp.minimum(max_angle, room_frac * jnp.maximum(room, 0.0))
    return RotationKeyFrame(axis=d.xaxis[jid], pivot=d.xanchor[jid], angle=angle)


def push_dir(scene: Scene, sim: SimConfig, trial: Trial) -> jax.Array:
    """GT moving direction of pull_push's second stage for one (unbatched) trial ``[3]``.

    The reverse of the first stage's motion at the point P' = P + move_distance * s * M where
    the first stage leaves the hand: the joint axis for a slide joint, the tangent of the arc
    through P' for a hinge, in the sign -task_sign.
    """
    d = kinematics(scene, trial.object_qpos)
    moved = trial.pose.contact + sim.move_distance * scene.scale * geometry.normalize(
        trial.pose.move_dir)
    return joint_move_dir(scene, d, moved, -trial.task_sign)


def regrasp_pose(scene: Scene, trial: Trial, first_delta: jax.Array) -> Pose:
    """GT second key-frame of pull_regrasp_push for one (unbatched) trial.

    Stage 1's grasp carried rigidly by the target link from the trial's initial state to its
    state at the stage boundary (target joint ``+ first_delta``, the other joints unchanged):
    P2 = T(P), z2 = R z, y2 = R y with (R, T) the link's motion, and M2 the closing direction
    at P2 (the joint axis for a slide joint, the arc tangent for a hinge, sign -task_sign).

    Args:
      scene: the trial's scene; trial: one Trial (its pose is stage 1's).
      first_delta: the target joint's change from t = 0 to the stage boundary ``[]``
        (``boundary_delta``).

    Returns:
      Pose (world frame).
    """
    d0 = kinematics(scene, trial.object_qpos)
    d1 = kinematics(scene, trial.object_qpos.at[target_index(scene)].add(first_delta))
    b = scene.target_body
    rot = d1.xmat[b] @ d0.xmat[b].T
    p2 = rot @ (trial.pose.contact - d0.xpos[b]) + d1.xpos[b]
    return Pose(contact=p2, up=rot @ trial.pose.up, forward=rot @ trial.pose.forward,
                move_dir=joint_move_dir(scene, d1, p2, -trial.task_sign))


def boundary_qpos(scene: Scene, object_qpos, delta) -> np.ndarray:
    """Object joint values at pull_regrasp_push's stage boundary (host): ``object_qpos [B,
    n_obj_q]`` with the target joint moved by ``delta [B]`` (``boundary_delta``), the others
    unchanged, float32."""
    q = np.array(object_qpos, np.float32)
    q[:, target_index(scene)] += np.asarray(delta, np.float32)
    return q


def boundary_delta(run, trials: Trial) -> jax.Array:
    """The target joint's change from t = 0 to pull_regrasp_push's stage boundary ``[B]``.

    Runs the task with stage 1's pose as a placeholder second key-frame: the controls up to
    the boundary (pull, let go, retreat) do not depend on it (``tasks`` module doc), so the
    state there is the real one.

    Args:
      run: a pull_regrasp_push rollout for the trials' scene (``tasks.make_task_rollout_fn``
        or ``native.make_native_task_rollout_fn``); trials: batched first key-frames.
    """
    return run(as_task_trials(trials, second=trials.pose)).stages.joint_delta[:, 0]


def task_trials(scene: Scene, sim: SimConfig, trials: Trial, task: str,
                first_delta: jax.Array | None = None) -> TaskTrial:
    """GT TaskTrials ``[B]`` from batched first key-frames ``trials [B]``.

    Args:
      scene: the trials' scene; sim: settings (move distance); trials: batched Trial.
      task: ``rotate`` (GT rotation, hinge joints only), ``pull_push`` (GT push_dir) or
        ``pull_regrasp_push`` (GT second pose, ``regrasp_pose``).
      first_delta: pull_regrasp_push only: the target joint's change to the stage boundary
        per trial ``[B]`` (``boundary_delta``).

    Raises:
      ValueError: unknown task, rotate on a slide joint, or pull_regrasp_push without
        ``first_delta``.
    """
    kind = check_task(task)
    if kind == "rotate":
        rot = jax.jit(jax.vmap(lambda t: rotate_keyframe(scene, t)))(trials)
        return as_task_trials(trials, rotation=rot)
    if kind == "pull_regrasp_push":
        if first_delta is None:
            raise ValueError("pull_regrasp_push's GT second key-frame needs first_delta, the "
                             "joint's change to the stage boundary (task_gt.boundary_delta)")
        second = jax.jit(jax.vmap(lambda t, dq: regrasp_pose(scene, t, dq)))(
            trials, jnp.asarray(first_delta, jnp.float32))
        return as_task_trials(trials, second=second)
    return as_task_trials(trials, push_dir=jax.jit(jax.vmap(
        lambda t: push_dir(scene, sim, t)))(trials))
