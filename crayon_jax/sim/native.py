"""Native MuJoCo backend: the same trial (plan, controls, attach rule, scoring) on the C engine.

Used as the reference the MJX rollout is tested against, and for CPU sweeps, where native
MuJoCo is far faster than MJX (reference/mjx_probe.md). Two paths:

- ``rollout`` (default without suction): the open-loop control sequences go through
  ``mujoco.rollout`` (C++ thread pool, one ``MjData`` per thread); first contacts come from the
  scene's contact sensors (``Scene.native_model``), the rest from the recorded states.
- ``step`` (suction, or on request): a Python ``mj_step`` loop per trial on a thread pool, which
  can switch the suction weld on at the first finger contact (each trial gets its own
  ``MjModel`` copy, since activation writes the weld's ``eq_data``).
"""

from __future__ import annotations

import concurrent.futures
import copy
import os
from collections.abc import Callable

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

from crayon_jax.sim.config import Preset
from crayon_jax.sim.plan import (
    PARK,
    control_sequence,
    initial_qpos,
    make_plan,
    target_index,
    validate_trials,
    weld_data,
)
from crayon_jax.sim.scene import Scene
from crayon_jax.sim.success import Measure, score
from crayon_jax.types import Outcome, TaskOutcome, TaskTrial, Trial


def _run_one(scene: Scene, sim, model: mujoco.MjModel, qpos0: np.ndarray, ctrl: np.ndarray,
             snap_steps: tuple[int, ...] = ()) -> dict:
    m = model
    d = mujoco.MjData(m)
    d.qpos[:] = qpos0
    d.ctrl[:] = ctrl[0]
    mujoco.mj_forward(m, d)
    start_dist = float(d.contact.dist[: d.ncon].min()) if d.ncon else np.inf
    tb = scene.target_body
    pos0, mat0 = d.xpos[tb].copy(), d.xmat[tb].reshape(3, 3).copy()
    is_hand, gbody = scene.geom_is_hand, scene.geom_body
    fingers = {m.body("finger_left").id, m.body("finger_right").id}
    weld_of = {int(b): k for k, b in enumerate(scene.weld_body)}
    ta = sim.settle_steps
    tm = ta + sim.approach_steps + sim.grasp_steps
    first_body, first_step, unstable, settle_vel = -1, -1, False, 0.0
    attached = False
    snaps = []
    for t in range(ctrl.shape[0]):
        d.ctrl[:] = ctrl[t]
        if scene.suction and not attached and ta <= t < tm and d.ncon:
            best = None
            for c in d.contact[: d.ncon]:
                g0, g1 = int(c.geom[0]), int(c.geom[1])
                hg, og = (g0, g1) if is_hand[g0] else (g1, g0)
                b = int(gbody[og])
                if c.dist < 0 and int(gbody[hg]) in fingers and b in weld_of:
                    if best is None or c.dist < best[0]:
                        best = (c.dist, b, c.pos.copy())
            if best is not None:
                _, b, point = best
                h = scene.hand_body
                row = weld_data(d.xpos[h], d.xmat[h].reshape(3, 3), d.xquat[h], d.xpos[b],
                                d.xmat[b].reshape(3, 3), d.xquat[b], point)
                m.eq_data[weld_of[b]] = np.asarray(row)
                d.eq_active[weld_of[b]] = 1
                attached = True
        mujoco.mj_step(m, d)
        if first_body < 0 and d.ncon:
            dist = d.contact.dist[: d.ncon]
            i = int(np.argmin(dist))
            if dist[i] < 0:
                g0, g1 = d.contact.geom[i]
                first_body = int(gbody[g1] if is_hand[g0] else gbody[g0])
                first_step = t
        if not np.all(np.isfinite(d.qpos)) or np.any(np.abs(d.qvel) > sim.blowup_vel):
            unstable = True
        if t == ta - 1 and scene.n_obj_q:
            settle_vel = float(np.max(np.abs(d.qvel[scene.obj_dadr])))
        # after mj_step, d.qpos is the state after step t and d.xpos that after step t - 1
        if t in snap_steps:
            snaps.append([float(d.qpos[scene.target_qadr]), unstable])
        if t - 1 in snap_steps:
            snaps[snap_steps.index(t - 1)] += [d.xpos[tb].copy(), d.xmat[tb].reshape(3, 3).copy()]
    extra = {} if not snap_steps else dict(
        snap_q=np.array([v[0] for v in snaps]), snap_unstable=np.array([v[1] for v in snaps]),
        snap_pos=np.stack([v[2] for v in snaps]), snap_mat=np.stack([v[3] for v in snaps]))
    return extra | dict(
        q_final=float(d.qpos[scene.target_qadr]), link_pos=d.xpos[tb].copy(),
        link_mat=d.xmat[tb].reshape(3, 3).copy(), link_pos0=pos0, link_mat0=mat0,
        first_body=first_body, first_step=first_step, start_dist=start_dist,
        settle_vel=settle_vel, unstable=unstable,
    )


def _link_poses(m: mujoco.MjModel, d: mujoco.MjData, body: int, qpos: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """World pose of ``body`` at joint states ``qpos [n, k, nq]`` (forward kinematics in ``d``):
    ``(pos [n, k, 3], mat [n, k, 3, 3])``."""
    n, k = qpos.shape[:2]
    pos, mat = np.zeros((n, k, 3)), np.zeros((n, k, 3, 3))
    for i in range(n):
        for j in range(k):
            d.qpos[:] = qpos[i, j]
            mujoco.mj_kinematics(m, d)
            pos[i, j], mat[i, j] = d.xpos[body], d.xmat[body].reshape(3, 3)
    return pos, mat


def _rollout_measure(scene: Scene, sim, qpos0: np.ndarray, ctrl: np.ndarray, threads: int,
                     snap_steps: tuple[int, ...] = ()) -> dict:
    """All trials through ``mujoco.rollout``; measurements from states and contact sensors.

    With ``snap_steps``, also ``snap_q [n, K]``, ``snap_pos [n, K, 3]``, ``snap_mat [n, K, 3,
    3]`` and ``snap_unstable [n, K]``: the target joint state after each of those steps.
    """
    m = scene.native_model
    n = qpos0.shape[0]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(m, spec)
    q_off = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_TIME)
    v_off = q_off + m.nq
    d = mujoco.MjData(m)
    state0 = np.zeros((n, nstate))
    tb = scene.target_body
    pos0, mat0, start = np.zeros((n, 3)), np.zeros((n, 3, 3)), np.full(n, np.inf)
    for i in range(n):
        d.qpos[:] = qpos0[i]
        d.qvel[:] = 0
        d.ctrl[:] = ctrl[i, 0]
        mujoco.mj_forward(m, d)
        if d.ncon:
            start[i] = d.contact.dist[: d.ncon].min()
        pos0[i], mat0[i] = d.xpos[tb], d.xmat[tb].reshape(3, 3)
        mujoco.mj_getState(m, d, state0[i], spec)
    datas = [mujoco.MjData(m) for _ in range(max(1, min(threads, n)))]
    state, sens = mj_rollout.rollout(m, datas, state0, ctrl)
    qpos, qvel = state[:, :, q_off:v_off], state[:, :, v_off:v_off + m.nv]
    found = sens[:, :, 0::2] > 0  # [n, T, n_sensor]
    dist = np.where(found, sens[:, :, 1::2], np.inf)
    any_t = found.any(axis=2)
    has = any_t.any(axis=1)
    first_step = np.where(has, any_t.argmax(axis=1), -1)
    first_sensor = dist[np.arange(n), np.maximum(first_step, 0)].argmin(axis=1)
    first_body = np.where(has, scene.sensor_body[first_sensor], -1)
    link_pos, link_mat = (x[:, 0] for x in _link_poses(m, d, tb, qpos[:, [-1]]))
    bad_t = ~np.isfinite(state).all(axis=2) | (
        np.abs(np.nan_to_num(qvel)) > sim.blowup_vel).any(axis=2)  # [n, T]
    unstable = bad_t.any(axis=1)
    ta = sim.settle_steps
    settle = (np.abs(qvel[:, ta - 1][:, scene.obj_dadr]).max(axis=1) if scene.n_obj_q
              else np.zeros(n))
    extra = {}
    if snap_steps:
        snap_pos, snap_mat = _link_poses(m, d, tb, qpos[:, list(snap_steps)])
        seen = np.cumsum(bad_t, axis=1) > 0
        extra = dict(snap_q=qpos[:, list(snap_steps), scene.target_qadr], snap_pos=snap_pos,
                     snap_mat=snap_mat, snap_unstable=seen[:, list(snap_steps)])
    return extra | dict(
        q_final=qpos[:, -1, scene.target_qadr], link_pos=link_pos, link_mat=link_mat,
        link_pos0=pos0, link_mat0=mat0, first_body=first_body.astype(np.int32),
        first_step=first_step.astype(np.int32), start_dist=start, settle_vel=settle,
        unstable=unstable)


def _check_mode(scene: Scene, mode: str) -> str:
    if mode == "auto":
        mode = "step" if scene.suction else "rollout"
    if mode not in ("rollout", "step"):
        raise ValueError(f"unknown native mode {mode!r}; use auto, rollout or step")
    if mode == "rollout" and scene.suction:
        raise ValueError(f"scene {scene.name}: suction needs mode='step'")
    return mode


def _measure_all(scene: Scene, sim, mode: str, threads: int, qpos0: np.ndarray,
                 ctrls: np.ndarray, snap: tuple[int, ...] = ()) -> dict:
    """Runs every trial (``qpos0 [n, nq]``, ``ctrls [n, T, nu]``); measurements as numpy
    arrays."""
    if mode == "rollout":
        return _rollout_measure(scene, sim, qpos0, ctrls, threads, snap)
    n = qpos0.shape[0]
    if scene.suction:
        models = [copy.copy(scene.mj_model) for _ in range(n)]  # eq_data is per trial
    else:
        models = [scene.mj_model] * n
    with concurrent.futures.ThreadPoolExecutor(threads) as pool:
        res = list(pool.map(
            lambda i: _run_one(scene, sim, models[i], qpos0[i], ctrls[i], snap), range(n)))
    return {k: np.stack([r[k] for r in res]) for k in res[0]}


def _measure_valid(scene: Scene, sim, mode: str, threads: int, qpos0, ctrls, valid,
                   snap: tuple[int, ...] = ()) -> dict:
    """``_measure_all`` of the rows with ``valid [n]`` True only, so a batch padded to a fixed
    size (``padded.pad_trials``: padding valid False) costs only its real trials. Padding rows
    get the first simulated row's measurements (their scores mean nothing; callers cut them
    off). A row's result does not depend on the others (each trial starts from its own
    state), so the real rows come out the same either way.

    Returns:
      ``{name: [n, ...]}`` jax arrays (picked on the host: no eager device op per batch).
    """
    qpos0, ctrls = np.asarray(qpos0, np.float64), np.asarray(ctrls, np.float64)
    rows = np.flatnonzero(np.asarray(valid, bool))
    pick = slice(None)  # every row real: nothing to pick
    if len(rows) < len(qpos0):
        rows = rows if len(rows) else np.zeros(1, int)
        pick = np.zeros(len(qpos0), int)
        pick[rows] = np.arange(len(rows))
        qpos0, ctrls = qpos0[rows], ctrls[rows]
    stack = _measure_all(scene, sim, mode, threads, qpos0, ctrls, snap)
    return {k: jnp.asarray(np.asarray(v)[pick]) for k, v in stack.items()}


def make_native_rollout_fn(scene: Scene, protocol: Preset, threads: int | None = None,
                           mode: str = "auto") -> Callable[[Trial], Outcome]:
    """Builds ``rollout(trials) -> Outcome`` running every trial on native MuJoCo.

    Args:
      scene: compiled scene.
      protocol: preset (same meaning as for the MJX rollout).
      threads: worker threads (default: all CPU cores).
      mode: ``auto`` (``rollout`` unless the scene uses suction), ``rollout`` or ``step``.

    Returns:
      A function of a batched Trial ``[B, ...]`` returning a batched Outcome (jax arrays).

    Raises:
      ValueError: unknown mode, or ``rollout`` requested for a suction scene (the weld is
        switched on by a closed-loop contact test that an open-loop rollout cannot make).
    """
    sim, rule = protocol.sim, protocol.success
    threads = threads or os.cpu_count() or 1
    mode = _check_mode(scene, mode)

    @jax.jit
    @jax.vmap
    def prepare(trial):
        plan = make_plan(scene, sim, trial)
        return plan, control_sequence(scene, sim, plan), initial_qpos(scene, plan)

    @jax.jit
    @jax.vmap
    def finish(trial, plan, meas):
        return score(scene, sim, rule, trial, plan, meas)

    ti = target_index(scene)

    def rollout(trials: Trial) -> Outcome:
        validate_trials(scene, trials)
        plans, ctrls, qpos0 = prepare(trials)
        stack = _measure_valid(scene, sim, mode, threads, qpos0, ctrls, trials.valid)
        return finish(trials, plans, Measure(q0=plans.object_qpos[:, ti], **stack))

    return rollout


def make_native_task_rollout_fn(scene: Scene, protocol: Preset, task: str,
                                threads: int | None = None, mode: str = "auto"
                                ) -> Callable[[TaskTrial], TaskOutcome]:
    """The native MuJoCo twin of ``tasks.make_task_rollout_fn`` (same plans, controls, scoring).

    Args:
      scene, protocol, threads, mode: as ``make_native_rollout_fn``.
      task: a ``tasks.TASK_KINDS`` kind.

    Returns:
      ``rollout(task_trials [B]) -> TaskOutcome`` (stages ``[B, S, ...]``).

    Raises:
      ValueError: unknown task kind or mode (as ``make_native_rollout_fn``).
    """
    from crayon_jax.sim import tasks
    from crayon_jax.sim.rollout import Snapshots

    tasks.check_task(task)
    sim, rule = protocol.sim, protocol.success
    threads = threads or os.cpu_count() or 1
    mode = _check_mode(scene, mode)
    snap = tasks.snap_steps(sim, task)

    @jax.jit
    @jax.vmap
    def prepare(tt):
        return tasks.prepare(scene, sim, task, tt)

    @jax.jit
    @jax.vmap
    def finish(tt, plans, meas, snaps):
        return tasks.score_task(scene, sim, rule, task, tt, plans, meas, snaps)

    def rollout(tts: TaskTrial) -> TaskOutcome:
        tasks.validate_task_trials(scene, tts)
        plans, ctrls, qpos0 = prepare(tts)
        stack = _measure_valid(scene, sim, mode, threads, qpos0, ctrls, tts.trial.valid, snap)
        snaps = None
        if snap:
            snaps = Snapshots(q=stack.pop("snap_q"), link_pos=stack.pop("snap_pos"),
                              link_mat=stack.pop("snap_mat"),
                              unstable=stack.pop("snap_unstable"))
        meas = Measure(q0=tasks.target_q0(scene, plans[0]), **stack)
        return finish(tts, plans, meas, snaps)

    return rollout


def settle_object_qpos(scene: Scene, object_qpos: np.ndarray, steps: int = 250,
                       vel_tol: float = 0.02, threads: int | None = None
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Lets sampled object states come to rest before the image is taken (PROTOCOL.md §1).

    Parts that gravity moves (heavy lids, laptop screens) fall until friction or a limit holds
    them; the trial then starts from where they rest, so both backends get the same settled
    state. The hand is parked out of reach by its servo.

    Args:
      scene: compiled scene.
      object_qpos: sampled object joint values ``[B, n_obj_q]``.
      steps: settle steps (default 1 s at 4 ms).
      vel_tol: max |object joint velocity| at the end to count as settled.
      threads: rollout threads (default: all cores).

    Returns:
      (settled object qpos ``[B, n_obj_q]``, settled flags ``[B]`` bool).
    """
    m = scene.native_model
    q = np.asarray(object_qpos, np.float64)
    n = q.shape[0]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    q_off = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_TIME)
    d = mujoco.MjData(m)
    state0 = np.zeros((n, mujoco.mj_stateSize(m, spec)))
    park = PARK * scene.scale
    ctrl = np.zeros((1, 1, m.nu))
    ctrl[..., scene.hand_act[:3]] = park
    for i in range(n):
        d.qpos[:] = m.qpos0
        d.qpos[scene.obj_qadr] = q[i]
        d.qpos[scene.hand_qadr[:3]] = park
        d.qvel[:] = 0
        mujoco.mj_getState(m, d, state0[i], spec)
    threads = threads or os.cpu_count() or 1
    datas = [mujoco.MjData(m) for _ in range(max(1, min(threads, n)))]
    state, _ = mj_rollout.rollout(m, datas, state0, np.broadcast_to(ctrl, (n, steps, m.nu)))
    qpos = state[:, -1, q_off:q_off + m.nq]
    qvel = state[:, -1, q_off + m.nq:q_off + m.nq + m.nv]
    settled = np.abs(qvel[:, scene.obj_dadr]).max(axis=1) < vel_tol if scene.n_obj_q else (
        np.ones(n, bool))
    return qpos[:, scene.obj_qadr], settled & np.isfinite(qpos).all(axis=1)
