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


MAX_APPROACH_COS = 0.5  # held grasps: unit(z) . M at most this (``held_grasp``)


def held_grasp(pose: Pose, max_cos: float = MAX_APPROACH_COS) -> np.ndarray:
    """Which contact poses hold the part rather than push it with the fingertips.

    A pull made by pushing the part with the fingertips (approach z along M, unit(z) . M
    near 1: the hand is behind the part) cannot be reversed with the same grasp; a grasp
    pulled straight back (z . M near -1, a handle) or sideways is.

    Args:
      pose: contact poses ``[N]`` (``up`` = approach z, ``move_dir`` = M).
      max_cos: largest unit(z) . M kept.

    Returns:
      bool ``[N]``: unit(z) . M <= ``max_cos``.
    """
    z = np.asarray(pose.up, np.float64).reshape(-1, 3)
    z = z / np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-12)
    return np.sum(z * np.asarray(pose.move_dir, np.float64).reshape(-1, 3), 1) <= max_cos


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


def carried_pose(scene: Scene, trial: Trial, delta: jax.Array, sign: jax.Array) -> Pose:
    """A trial's grasp carried rigidly by the target link when its joint moves by ``delta``.

    For one (unbatched) trial: from its initial state to the state with the target joint
    ``+ delta`` (the other joints unchanged), P2 = T(P), z2 = R z, y2 = R y with (R, T) the
    link's motion, and M2 the joint's moving direction at P2 in ``sign`` (the joint axis for
    a slide joint, the arc tangent for a hinge).

    Args:
      scene: the trial's scene; trial: one Trial (its pose is the grasp).
      delta: the target joint's change ``[]``; sign: M2's joint sign ``[]`` (+1 opens).

    Returns:
      Pose (world frame).
    """
    d0 = kinematics(scene, trial.object_qpos)
    d1 = kinematics(scene, trial.object_qpos.at[target_index(scene)].add(delta))
    b = scene.target_body
    rot = d1.xmat[b] @ d0.xmat[b].T
    p2 = rot @ (trial.pose.contact - d0.xpos[b]) + d1.xpos[b]
    return Pose(contact=p2, up=rot @ trial.pose.up, forward=rot @ trial.pose.forward,
                move_dir=joint_move_dir(scene, d1, p2, sign))


def regrasp_pose(scene: Scene, trial: Trial, first_delta: jax.Array) -> Pose:
    """GT second key-frame of pull_regrasp_push for one (unbatched) trial.

    Stage 1's grasp carried by the target link to its state at the stage boundary (target
    joint ``+ first_delta``; ``carried_pose``), with M2 the closing direction there (sign
    -task_sign).

    Args:
      scene: the trial's scene; trial: one Trial (its pose is stage 1's).
      first_delta: the target joint's change from t = 0 to the stage boundary ``[]``
        (``boundary_delta``).

    Returns:
      Pose (world frame).
    """
    return carried_pose(scene, trial, first_delta, -trial.task_sign)


def clears_margin(outcome, min_delta: float, margin: float) -> np.ndarray:
    """Task trials that succeed with room to spare (host): ``[B]`` bool, True where the task
    succeeded and every stage moved the target joint by at least ``(1 + margin) *
    min_delta`` (rad or m), so a second engine whose stage motion differs by less than
    ``margin * min_delta`` still clears the success threshold.

    A robust task GT keeps only such trials, as the primitive trial sets keep poses that
    survive a stated perturbation: a GT trial whose success hangs on the last 0.001 rad of a
    0.03 rad threshold measures threshold noise, not the policy or the engine.

    Args:
      outcome: a batched ``TaskOutcome`` (success ``[B]``, stages.joint_delta ``[B, S]``).
      min_delta: the success rule's |dq| threshold (``SuccessConfig.min_delta``).
      margin: the fraction of ``min_delta`` every stage must clear it by (>= 0).
    """
    return stages_clear(outcome.success, outcome.stages.joint_delta, min_delta, margin)


def stages_clear(success, stage_delta, min_delta: float, margin: float) -> np.ndarray:
    """``clears_margin`` on arrays (host): ``success [B]`` bool, ``stage_delta [B, S]`` each
    stage's target-joint motion -> ``[B]`` bool (a stored task record's fields, e.g.)."""
    if margin < 0:
        raise ValueError(f"margin must be >= 0, got {margin}")
    success = np.asarray(success, bool)
    moved = np.abs(np.asarray(stage_delta, np.float64)).reshape(len(success), -1) >= (
        1.0 + margin) * min_delta
    return success & np.all(moved, axis=1)


def boundary_qpos(scene: Scene, object_qpos, delta) -> np.ndarray:
    """Object joint values at pull_regrasp_push's stage boundary (host): ``object_qpos [B,
    n_obj_q]`` with the target joint moved by ``delta [B]`` (``boundary_delta``), the others
    unchanged, float32."""
    q = np.array(object_qpos, np.float32)
    q[:, target_index(scene)] += np.asarray(delta, np.float32)
    return q


def first_stage(run, trials: Trial):
    """pull_regrasp_push's stage 1 (pull, let go, back off) alone: its ``Outcome`` ``[B]``.

    Runs the task with stage 1's pose as a placeholder second key-frame: the controls up to
    the stage boundary do not depend on it (``tasks`` module doc), so stage 1's score and the
    state at the boundary are the real ones.

    Args:
      run: a pull_regrasp_push rollout for the trials' scene (``tasks.make_task_rollout_fn``
        or ``native.make_native_task_rollout_fn``); trials: batched first key-frames.
    """
    stages = run(as_task_trials(trials, second=trials.pose)).stages
    return jax.tree_util.tree_map(lambda x: x[:, 0], stages)


def boundary_delta(run, trials: Trial) -> jax.Array:
    """The target joint's change from t = 0 to pull_regrasp_push's stage boundary ``[B]``
    (``first_stage``'s joint_delta)."""
    return first_stage(run, trials).joint_delta


def search_second(key: jax.Array, scene: Scene, samples, prim, trials: Trial, carried: Pose,
                  delta, n_cand: int, accept=None) -> tuple[Pose, np.ndarray]:
    """pull_regrasp_push's second key-frames by search (PROTOCOL.md §4 labelling by search).

    Per trial: the carried grasp (``carried``, from ``regrasp_pose``) if it succeeds as a
    push primitive from the stage-boundary state (target joint + ``delta``, reversed sign),
    else the first of ``n_cand`` surface-sampled poses there that does, else the carried
    grasp.

    Args:
      key: PRNG key; scene: the trials' scene; samples: its target link's
        ``partnet.SurfaceSamples``; prim: the scene's native primitive rollout
        (``native.make_native_rollout_fn``); trials: first key-frames ``[K]`` (their object
        state at t = 0 and task sign); carried: carried grasps ``[K]``; delta: joint change
        to the boundary ``[K]`` (``boundary_delta``); n_cand: surface samples per trial.
      accept: optional ``accept(poses [M], rows [M]) -> bool [M]``, a further test of a
        second key-frame for trial ``rows`` (e.g. its contact in the trial's camera view).

    Returns:
      (second Pose ``[K]`` as host arrays, found ``[K]``: 0 the carried grasp, j > 0 the j-th
      sample, -1 none).
    """
    from crayon_jax.sim import partnet

    qb = boundary_qpos(scene, trials.object_qpos, delta)
    signs = -np.asarray(trials.task_sign, np.float32)
    carried = jax.tree_util.tree_map(np.asarray, carried)
    ok_c = np.asarray(prim(trials.replace(object_qpos=jnp.asarray(qb), pose=carried,
                                          task_sign=jnp.asarray(signs))).success)
    if accept is not None:
        ok_c = ok_c & np.asarray(accept(carried, np.arange(len(ok_c))), bool)
    found = np.where(ok_c, 0, -1)
    miss = np.nonzero(~ok_c)[0]  # only these are searched
    if n_cand < 1 or not len(miss):
        return carried, found
    cands = partnet.surface_trials_at(key, scene, samples, np.repeat(qb[miss], n_cand, 0),
                                      np.repeat(signs[miss], n_cand))
    ok_s = np.asarray(prim(cands).success)
    if accept is not None:
        ok_s = ok_s & np.asarray(accept(cands.pose, np.repeat(miss, n_cand)), bool)
    ok_s = ok_s.reshape(len(miss), n_cand)
    hit = ok_s.any(1)
    found[miss[hit]] = np.argmax(ok_s[hit], axis=1) + 1
    pick = np.arange(len(miss))[hit] * n_cand + found[miss[hit]] - 1
    second = jax.tree_util.tree_map(np.copy, carried)
    for c, s in zip(jax.tree_util.tree_leaves(second), jax.tree_util.tree_leaves(cands.pose),
                    strict=True):
        c[miss[hit]] = np.asarray(s)[pick]
    return second, found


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
