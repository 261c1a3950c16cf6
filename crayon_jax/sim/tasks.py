"""Multi-key-frame tasks (PROTOCOL.md §2.4) as their own static trial programs: rotate, pull_push.

Each task kind is a separate compiled program (``make_task_rollout_fn``), so the primitive's
program (``rollout.make_rollout_fn``) does not grow. Both tasks reuse the primitive's plan,
control sequence and scorer; only what differs is here.

**rotate** (two key-frames). Key-frame 1 is the primitive's contact pose (P, z, y); key-frame 2
is the same hand turned rigidly by ``angle`` about ``axis`` through ``pivot``
(``types.RotationKeyFrame``; e.g. a revolute joint's axis through its hinge). Phases: settle,
approach, grasp (as the primitive), then over ``move_steps`` the hand's servo targets follow
``R(a(t) angle) (x - pivot) + pivot`` for position and ``R(a(t) angle) rot`` for orientation,
with ``a`` the primitive's smooth-step ramp, then hold. No translation move. Success: the
primitive's strict rule with the joint sign ``task_sign`` and, as the directional check, the
cosine between the touched point's displacement and the *commanded* displacement of P, the
chord ``R(angle) (P - pivot) + pivot - P`` (the rotation analogue of the primitive's M),
above ``min_cos``. The released scorer's axis snapping (``move_mode``) applies to translations
only; rotate always scores against the chord.

**pull_push** (long-horizon: two primitives chained in one rollout, the hand holding on).
Stage 1 is the primitive with ``task_sign`` s (pull: s = +1); stage 2 then moves the held hand
``move_distance * scale`` along ``push_dir`` over ``move_steps`` and holds for ``hold_steps``,
scored with sign -s. Stage 1 ends after its own hold step (the snapshot step). Each stage is
scored by ``success.score`` on its own window: stage 1 exactly as the primitive (t = 0 to the
snapshot); stage 2 from the snapshot to the end, with the touched point being the link point
that was at P at t = 0, no start-collision or settle test (the hand is holding the part) and
the first contact of the whole rollout. Success = both stages succeed; ``reason`` is the first
failed stage's code and each stage keeps its own code.

Measured (``experiments/gt_tasks.py``, 17 shared objects, strict, native; raw
``benchmarks/raw/tasks_cpu_2026-12-18.json``): on primitive-validated grasps with the GT
key-frames of ``sim/task_gt.py``, rotate succeeds on 122/126 trials, pull_push on 35/35 of
prismatic joints but 17/51 of revolute ones: the straight-line pull loses the grip on small
hinges (faucet levers: no hand contact left at the end of the pull), so the push moves nothing.
MJX and native agree on 64/65 rotate and 43/46 pull_push trials (3 of the 4 misses on box
lid 100174, 1 on microwave door 7236).

**pull_regrasp_push** (long-horizon as two key-frames, each a contact pose: the paper's
key-frame sequence). Stage 1 is the primitive (pull, sign s); then the hand lets go and
grasps again at the second key-frame ``TaskTrial.second`` (contact P2, z2, y2, M2) and
moves along M2 with sign -s. After stage 1's hold step (the snapshot): release (fingers open
over the first half of ``grasp_steps``, then still), retreat by the approach length along
-z1 over ``approach_steps``, transit to P2's pre-contact point over ``move_steps`` (smooth
step, the orientation along the shortest arc from stage 1's to stage 2's), approach, grasp,
move and hold as the primitive. The stage boundary is after the retreat (``snap_steps``:
the hand has let go and backed off, where a second key-frame image would be taken; opening
the fingers can kick a small part on). Stage 1 is scored from t = 0 to the boundary, stage 2
from the boundary to the end with P2 as the touched point, no start-collision or settle test,
and the first contact of the whole rollout (stage 2's own first contact is not recorded).
Finger gripper only (a suction weld is attached once). Its GT second key-frame is stage 1's
grasp carried by the part to where it is at the boundary (``task_gt.regrasp_pose``): on a
small hinge that the straight pull lets slip, stage 2 grasps the part where it now is
instead of pushing air. The controls up to the boundary do not depend on the second
key-frame, so a run with any placeholder there measures that state
(``task_gt.boundary_delta``).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax import geometry
from crayon_jax.names import did_you_mean
from crayon_jax.sim import hand as hand_lib
from crayon_jax.sim.config import Preset, SimConfig, SuccessConfig
from crayon_jax.sim.plan import (
    Plan,
    control_sequence,
    initial_qpos,
    make_plan,
    smooth_step,
    target_index,
    validate_trials,
)
from crayon_jax.sim.rollout import CompiledRollout, Snapshots, make_simulate, simulation_context
from crayon_jax.sim.scene import Scene
from crayon_jax.sim.success import Measure, score
from crayon_jax.types import Outcome, TaskOutcome, TaskTrial, Trial

TASK_KINDS = ("rotate", "pull_push", "pull_regrasp_push")
N_STAGES = {"rotate": 1, "pull_push": 2, "pull_regrasp_push": 2}


def check_task(task: str) -> str:
    """Returns ``task`` if it is a task kind.

    Raises:
      ValueError: unknown task kind (did-you-mean and the known kinds in the message).
    """
    if task not in TASK_KINDS:
        raise ValueError(f"unknown task {task!r}{did_you_mean(task, TASK_KINDS)} known tasks: "
                         f"{list(TASK_KINDS)}")
    return task


def regrasp_steps(sim: SimConfig) -> int:
    """Steps of pull_regrasp_push's second stage: release, retreat, transit, approach, grasp,
    move, hold (module doc)."""
    return 2 * (sim.grasp_steps + sim.approach_steps + sim.move_steps) + sim.hold_steps


def total_steps(sim: SimConfig, task: str) -> int:
    """Physics steps of one task trial: rotate as the primitive, pull_push adds a move + hold,
    pull_regrasp_push adds ``regrasp_steps``."""
    extra = {"rotate": 0, "pull_push": sim.move_steps + sim.hold_steps,
             "pull_regrasp_push": regrasp_steps(sim)}
    return sim.total_steps + extra[check_task(task)]


def snap_steps(sim: SimConfig, task: str) -> tuple[int, ...]:
    """Step indices whose end state is recorded, the two-stage tasks' stage boundary:
    pull_push after stage 1's hold step, pull_regrasp_push after the retreat (the transit's
    first step, whose control is still independent of the second key-frame); none for
    rotate."""
    kind = check_task(task)
    if kind == "pull_regrasp_push":
        return (sim.total_steps + sim.grasp_steps + sim.approach_steps,)
    return (sim.total_steps - 1,) if kind == "pull_push" else ()


def regrasp_controls(scene: Scene, sim: SimConfig, first: Plan, second: Plan,
                     end: jax.Array) -> jax.Array:
    """Controls of pull_regrasp_push's second stage (module doc), following stage 1's last.

    Args:
      scene: compiled scene (finger gripper); sim: settings.
      first, second: the stages' Plans; end: stage 1's last control row ``[nu]``.

    Returns:
      ctrl ``[regrasp_steps(sim), nu]``: the hand starts at ``end``'s targets, is back by
      ``first.pre - first.grasp`` after the retreat, at ``second.pre`` with ``second.rot``
      after the transit, and ends at ``second.grasp + second.move`` with closed fingers.
    """
    n = regrasp_steps(sim)
    t = jnp.arange(n, dtype=jnp.float32)
    starts = np.cumsum([0, sim.grasp_steps, sim.approach_steps, sim.move_steps,
                        sim.approach_steps, sim.grasp_steps])
    half = max(sim.grasp_steps // 2, 1)
    p_end = end[scene.hand_act[:3]]
    back = p_end + (first.pre - first.grasp)
    a_ret = jnp.clip((t - starts[1]) / sim.approach_steps, 0.0, 1.0)
    a_tr = smooth_step(t, starts[2], sim.move_steps)
    a_app = jnp.clip((t - starts[3]) / sim.approach_steps, 0.0, 1.0)
    a_mov = smooth_step(t, starts[5], sim.move_steps)
    pos = (p_end + a_ret[:, None] * (back - p_end) + a_tr[:, None] * (second.pre - back)
           + a_app[:, None] * (second.grasp - second.pre) + a_mov[:, None] * second.move)
    rots = geometry.interpolate_rotation(first.rot, second.rot, a_tr)
    # continuous hinge targets from stage 1's (euler_from_rot(rots[0]) == first.euler)
    euler = jnp.unwrap(hand_lib.euler_from_rot(rots), axis=0)
    opened = jnp.clip(t / half, 0.0, 1.0) - jnp.clip((t - starts[4]) / half, 0.0, 1.0)
    ctrl = jnp.zeros((n, scene.mj_model.nu))
    ctrl = ctrl.at[:, scene.hand_act[:3]].set(pos).at[:, scene.hand_act[3:]].set(euler)
    return ctrl.at[:, scene.finger_act].set((scene.finger_open * opened)[:, None])


def _finite_dir(v: jax.Array) -> jax.Array:
    return jnp.all(jnp.isfinite(v)) & (jnp.linalg.norm(jnp.nan_to_num(v)) > 1e-6)


def chord(contact: jax.Array, axis: jax.Array, pivot: jax.Array, angle: jax.Array
          ) -> jax.Array:
    """Displacement of ``contact`` turned by ``angle`` about ``axis`` through ``pivot``.

    Args:
      contact, axis, pivot: ``[3]``; angle: ``[]`` (rad).

    Returns:
      ``R (contact - pivot) + pivot - contact`` ``[3]`` (e.g. P = (1, 0, 0), z axis through the
      origin, 90 degrees: (-1, 1, 0)).
    """
    rot = geometry.axis_angle_matrix(axis, angle)
    return rot @ (contact - pivot) + pivot - contact


def prepare(scene: Scene, sim: SimConfig, task: str, tt: TaskTrial
            ) -> tuple[tuple[Plan, ...], jax.Array, jax.Array]:
    """Plans, controls and initial state of one (unbatched) task trial.

    Invalid second key-frames (non-finite or zero axis / push direction, non-finite pivot or
    angle) park the hand like an invalid pose, and every stage reports ``unparsed``.

    Args:
      scene: compiled scene; sim: settings; task: task kind; tt: one TaskTrial.

    Returns:
      (one scoring Plan per stage, ctrl ``[total_steps(sim, task), nu]``, qpos0 ``[nq]``).
    """
    check_task(task)
    trial = tt.trial
    if task == "rotate":
        rk = tt.rotation
        ok2 = (_finite_dir(rk.axis) & jnp.all(jnp.isfinite(rk.pivot))
               & jnp.isfinite(rk.angle))
    elif task == "pull_push":
        ok2 = _finite_dir(tt.push_dir)
    else:
        if scene.suction:
            raise ValueError(f"scene {scene.name}: pull_regrasp_push needs the finger gripper "
                             "(the suction weld is attached once); use pull_push")
        second = make_plan(scene, sim, trial.replace(pose=tt.second,
                                                     task_sign=-trial.task_sign))
        ok2 = second.inputs_ok
    # an unusable second key-frame makes the first unusable too: make_plan then parks the hand
    contact = jnp.where(ok2, trial.pose.contact, jnp.nan)
    trial = trial.replace(pose=trial.pose.replace(contact=contact))
    first = make_plan(scene, sim, trial)
    qpos0 = initial_qpos(scene, first)
    if task == "rotate":
        axis = geometry.normalize(jnp.where(ok2, jnp.nan_to_num(rk.axis), jnp.array([0, 0, 1.0])))
        pivot = jnp.where(ok2, jnp.nan_to_num(rk.pivot), first.contact)
        angle = jnp.where(ok2, jnp.nan_to_num(rk.angle), 0.0)
        held = first.replace(move=jnp.zeros(3))
        ctrl = control_sequence(scene, sim, held)
        t = jnp.arange(ctrl.shape[0], dtype=jnp.float32)
        tm = sim.settle_steps + sim.approach_steps + sim.grasp_steps
        rots = geometry.axis_angle_matrix(axis, smooth_step(t, tm, sim.move_steps) * angle)
        pos = ctrl[:, scene.hand_act[:3]]
        # pos + (R - I)(pos - pivot) = R (pos - pivot) + pivot, exact where R = I
        pos = pos + jnp.einsum("tij,tj->ti", rots - jnp.eye(3), pos - pivot)
        # continuous hinge targets: euler_from_rot wraps at +-pi, the servo must not
        euler = jnp.unwrap(hand_lib.euler_from_rot(rots @ first.rot), axis=0)
        ctrl = ctrl.at[:, scene.hand_act[:3]].set(pos).at[:, scene.hand_act[3:]].set(euler)
        d = chord(first.contact, axis, pivot, angle)
        scored = held.replace(move_dir=geometry.normalize(jnp.where(
            jnp.linalg.norm(d) > 1e-9, d, jnp.array([0, 0, 1.0]))))
        return (scored,), ctrl, qpos0
    if task == "pull_regrasp_push":
        ctrl1 = control_sequence(scene, sim, first)
        ctrl = jnp.concatenate([ctrl1, regrasp_controls(scene, sim, first, second, ctrl1[-1])])
        return (first, second), ctrl, qpos0
    second = make_plan(scene, sim, trial.replace(
        pose=trial.pose.replace(move_dir=tt.push_dir), task_sign=-trial.task_sign))
    ctrl1 = control_sequence(scene, sim, first)
    t2 = jnp.arange(sim.move_steps + sim.hold_steps, dtype=jnp.float32)
    tail = jnp.broadcast_to(ctrl1[-1], (t2.shape[0], ctrl1.shape[1]))
    pos2 = tail[:, scene.hand_act[:3]] + smooth_step(t2, 0, sim.move_steps)[:, None] * second.move
    ctrl = jnp.concatenate([ctrl1, tail.at[:, scene.hand_act[:3]].set(pos2)])
    return (first, second), ctrl, qpos0


def score_task(scene: Scene, sim: SimConfig, rule: SuccessConfig, task: str, tt: TaskTrial,
               plans: tuple[Plan, ...], meas: Measure, snaps: Snapshots | None
               ) -> TaskOutcome:
    """Scores every stage of one (unbatched) task trial and combines them (module doc).

    Args:
      scene, sim, rule: as ``success.score``; task: task kind; tt: the TaskTrial.
      plans: ``prepare``'s scoring plans; meas: whole-rollout measurements; snaps: the
        snapshots at ``snap_steps(sim, task)`` (leaves ``[K, ...]``; None for rotate).

    Returns:
      TaskOutcome (stage leaves ``[S, ...]``).
    """
    trial = tt.trial
    if check_task(task) == "rotate":
        stages = [score(scene, sim, rule, trial, plans[0], meas)]
    else:
        first, second = plans
        m1 = meas.replace(q_final=snaps.q[0], link_pos=snaps.link_pos[0],
                          link_mat=snaps.link_mat[0], unstable=snaps.unstable[0])
        out1 = score(scene, sim, rule, trial, first, m1)
        m2 = meas.replace(q0=snaps.q[0], link_pos0=snaps.link_pos[0],
                          link_mat0=snaps.link_mat[0],
                          start_dist=jnp.array(jnp.inf, meas.start_dist.dtype),
                          settle_vel=jnp.zeros_like(meas.settle_vel))
        # stage 2's touched point: pull_push's hand holds on, so the link point that was at
        # P at t = 0; pull_regrasp_push's is its own contact P2
        p2 = first.contact + out1.touched_disp if task == "pull_push" else second.contact
        out2 = score(scene, sim, rule, trial.replace(task_sign=-trial.task_sign),
                     second.replace(contact=p2, inputs_ok=first.inputs_ok & second.inputs_ok),
                     m2)
        stages = [out1, out2]
    return combine_stages(stages)


def combine_stages(stages: list[Outcome]) -> TaskOutcome:
    """Overall success, the first failed stage's reason and its index from stage Outcomes.

    Args:
      stages: unbatched Outcomes in stage order.

    Returns:
      TaskOutcome with the stages stacked on a leading ``[S]`` axis.
    """
    succ = jnp.stack([o.success for o in stages])
    reason = jnp.stack([o.reason for o in stages])
    failed = jnp.argmin(succ.astype(jnp.int32))  # first False; 0 if all succeeded (masked below)
    ok = jnp.all(succ)
    return TaskOutcome(
        success=ok,
        reason=jnp.where(ok, reason[-1], reason[failed]).astype(jnp.int32),
        failed_stage=jnp.where(ok, -1, failed).astype(jnp.int32),
        stages=jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *stages),
    )


def validate_task_trials(scene: Scene, tts: TaskTrial) -> int:
    """Checks a batched TaskTrial's shapes on the host (as ``plan.validate_trials``).

    Returns:
      The batch size B.

    Raises:
      ValueError: a field has the wrong shape (named in the message).
    """
    n = validate_trials(scene, tts.trial)
    expect = {"rotation.axis": (tts.rotation.axis, (n, 3)),
              "rotation.pivot": (tts.rotation.pivot, (n, 3)),
              "rotation.angle": (tts.rotation.angle, (n,)),
              "push_dir": (tts.push_dir, (n, 3)),
              **{f"second.{k}": (getattr(tts.second, k), (n, 3))
                 for k in ("contact", "up", "forward", "move_dir")}}
    for name, (value, shape) in expect.items():
        if tuple(np.shape(value)) != shape:
            raise ValueError(f"TaskTrial.{name} has shape {tuple(np.shape(value))}, expected "
                             f"{shape} (batch {n}, scene {scene.name})")
    return n


def target_q0(scene: Scene, plan: Plan) -> jax.Array:
    """The target joint's initial value from a (batched) Plan ``[B]``."""
    if not scene.n_obj_q:
        return jnp.zeros(plan.object_qpos.shape[:-1])
    return plan.object_qpos[..., target_index(scene)]


def make_task_rollout_fn(scene: Scene, protocol: Preset, task: str
                         ) -> Callable[[TaskTrial], TaskOutcome]:
    """Builds the batched MJX program of one task kind for one scene (one compile per kind).

    Args:
      scene: compiled scene; protocol: preset; task: a ``TASK_KINDS`` kind.

    Returns:
      ``rollout(task_trials) -> TaskOutcome``, jit-compiled (leaves ``[B, ...]`` in, ``[B, ...]``
      and stages ``[B, S, ...]`` out), a ``rollout.CompiledRollout``.

    Raises:
      ValueError: unknown task kind or bad ``hull_buckets``.
    """
    check_task(task)
    sim, rule = protocol.sim, protocol.success
    simulate = make_simulate(scene, sim, snap_steps(sim, task))

    def traced(tts: TaskTrial) -> TaskOutcome:
        with simulation_context(sim):
            plans, ctrl, qpos0 = jax.vmap(lambda tt: prepare(scene, sim, task, tt))(tts)
            meas, snaps = simulate(qpos0, ctrl, target_q0(scene, plans[0]))
            return jax.vmap(lambda tt, p, me, sn: score_task(scene, sim, rule, task, tt, p, me,
                                                              sn))(tts, plans, meas, snaps)

    simulation_context(sim)
    return CompiledRollout(scene=scene, jitted=jax.jit(traced), validate=validate_task_trials)


def as_task_trials(trials: Trial, rotation=None, push_dir=None, second=None) -> TaskTrial:
    """Wraps batched primitive Trials ``[B]`` into TaskTrials, filling the unused key-frames.

    Args:
      trials: batched Trial; rotation: RotationKeyFrame ``[B]`` (rotate); push_dir ``[B, 3]``
        (pull_push); second: Pose ``[B]`` (pull_regrasp_push). Whichever is None is filled
        with zeros (ignored by the other tasks; a zero pose is ``unparsed``).
    """
    from crayon_jax.types import Pose, RotationKeyFrame

    n = np.shape(trials.task_sign)[0]
    z3 = jnp.zeros((n, 3))
    if rotation is None:
        rotation = RotationKeyFrame(axis=z3, pivot=z3, angle=jnp.zeros(n))
    if push_dir is None:
        push_dir = z3
    if second is None:
        second = Pose(contact=z3, up=z3, forward=z3, move_dir=z3)
    return TaskTrial(trial=trials, rotation=rotation, push_dir=push_dir, second=second)
