"""Native MuJoCo backend: the same trial (plan, controls, attach rule, scoring) on the C engine.

Used as the reference the MJX rollout is tested against, and for CPU sweeps, where native
MuJoCo is far faster than MJX (reference/mjx_probe.md). Trials run on a thread pool (MuJoCo
releases the GIL inside ``mj_step``); each worker owns its ``MjData`` (and, in suction mode, its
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

from crayon_jax.sim.config import Protocol
from crayon_jax.sim.rollout import (
    control_sequence,
    initial_qpos,
    make_plan,
    validate_trials,
    weld_data,
)
from crayon_jax.sim.scene import Scene
from crayon_jax.sim.success import Measure, score
from crayon_jax.types import Outcome, Trial


def _run_one(scene: Scene, sim, model: mujoco.MjModel, qpos0: np.ndarray, ctrl: np.ndarray
             ) -> dict:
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
    for t in range(sim.total_steps):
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
    return dict(
        q_final=float(d.qpos[scene.target_qadr]), link_pos=d.xpos[tb].copy(),
        link_mat=d.xmat[tb].reshape(3, 3).copy(), link_pos0=pos0, link_mat0=mat0,
        first_body=first_body, first_step=first_step, start_dist=start_dist,
        settle_vel=settle_vel, unstable=unstable,
    )


def make_native_rollout_fn(scene: Scene, protocol: Protocol, threads: int | None = None
                           ) -> Callable[[Trial], Outcome]:
    """Builds ``rollout(trials) -> Outcome`` running every trial on native MuJoCo.

    Args:
      scene: compiled scene.
      protocol: preset (same meaning as for the MJX rollout).
      threads: worker threads (default: all CPU cores).

    Returns:
      A function of a batched Trial ``[B, ...]`` returning a batched Outcome (jax arrays).
    """
    sim, rule = protocol.sim, protocol.success
    threads = threads or os.cpu_count() or 1

    @jax.jit
    @jax.vmap
    def prepare(trial):
        plan = make_plan(scene, sim, trial)
        return plan, control_sequence(scene, sim, plan), initial_qpos(scene, plan)

    @jax.jit
    @jax.vmap
    def finish(trial, plan, meas):
        return score(scene, sim, rule, trial, plan, meas)

    ti = int(np.nonzero(scene.obj_qadr == scene.target_qadr)[0][0])

    def rollout(trials: Trial) -> Outcome:
        validate_trials(scene, trials)
        plans, ctrls, qpos0 = prepare(trials)
        ctrls, qpos0 = np.asarray(ctrls, np.float64), np.asarray(qpos0, np.float64)
        n = qpos0.shape[0]
        if scene.suction:
            models = [copy.copy(scene.mj_model) for _ in range(n)]  # eq_data is per trial
        else:
            models = [scene.mj_model] * n
        with concurrent.futures.ThreadPoolExecutor(threads) as pool:
            res = list(pool.map(lambda i: _run_one(scene, sim, models[i], qpos0[i], ctrls[i]),
                                range(n)))
        stack = {k: jnp.asarray(np.stack([r[k] for r in res])) for k in res[0]}
        meas = Measure(q0=plans.object_qpos[:, ti], **stack)
        return finish(trials, plans, meas)

    return rollout
