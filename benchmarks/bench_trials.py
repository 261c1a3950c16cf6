"""Trial throughput and compile time of the MJX rollout vs native MuJoCo, on the fixtures.

Usage:
  python benchmarks/bench_trials.py --batches 256,1024,4096,16384 --out results.json

For each batch size: jit compile time (lower + compile) and trials/s of the full primitive
(settle, approach, grasp, move, hold; PROTOCOL.md §2) on MJX, with the ground-truth policy's
strict success rate as a sanity check. Baselines in the same run, same control sequences:
``mujoco.rollout`` with one thread per host core (physics only) and the project's full native
backend (``sim/native.py``, physics + contact tracking + scoring).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from _timing import compile_and_time
from mujoco import rollout as mj_rollout

from crayon_jax.sim import config, fixtures, native, rollout, samplers
from crayon_jax.sim import plan as trial_plan


def bench_scene(fixture: str, joint: str, batches: list[int], native_n: int, repeats: int,
                full_pairs: bool = False):
    fx = fixtures.make_fixture(fixture)
    sc = fx.make_scene(joint, scale=1.0, full_pairs=full_pairs)
    proto = config.get_preset("strict")
    fn = rollout.make_rollout_fn(sc, proto)
    rows = []
    for b in batches:
        trials = samplers.batch(samplers.gt_trial, jax.random.PRNGKey(b), b, sc,
                                fx.handles[joint], task="mixed")
        out, compile_s, run_s = compile_and_time(fn.jitted, trials, repeats)
        rows.append(dict(scene=sc.name, pairs=sc.n_pairs, batch=b, compile_s=compile_s,
                         run_s=run_s, trials_per_s=b / run_s,
                         gt_success=float(jnp.mean(out.success))))
        print(json.dumps(rows[-1]), flush=True)

    # Native baselines on the same trials (first native_n of the largest batch).
    n = min(native_n, batches[-1])
    trials = samplers.batch(samplers.gt_trial, jax.random.PRNGKey(7), n, sc, fx.handles[joint],
                            task="mixed")
    def _prep(tr):
        plan = trial_plan.make_plan(sc, proto.sim, tr)
        return trial_plan.control_sequence(sc, proto.sim, plan), trial_plan.initial_qpos(sc, plan)

    prep = jax.jit(jax.vmap(_prep))
    ctrl, qpos0 = (np.asarray(x, np.float64) for x in prep(trials))
    m = sc.mj_model
    d = mujoco.MjData(m)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros((n, mujoco.mj_stateSize(m, spec)))
    for i in range(n):
        d.qpos[:] = qpos0[i]
        d.qvel[:] = 0
        mujoco.mj_getState(m, d, state0[i], spec)
    threads = os.cpu_count() or 1
    datas = [mujoco.MjData(m) for _ in range(threads)]
    mj_rollout.rollout(m, datas, state0[:threads], ctrl[:threads])  # warm-up
    t0 = time.perf_counter()
    mj_rollout.rollout(m, datas, state0, ctrl)
    rollout_tps = n / (time.perf_counter() - t0)
    nat_fn = native.make_native_rollout_fn(sc, proto, threads=threads)
    nat_fn(trials)  # first call compiles the jitted plan/score helpers for this batch size
    t0 = time.perf_counter()
    nat_out = nat_fn(trials)
    native_tps = n / (time.perf_counter() - t0)
    base = dict(scene=sc.name, threads=threads, n=n, mujoco_rollout_trials_per_s=rollout_tps,
                native_backend_trials_per_s=native_tps,
                native_gt_success=float(jnp.mean(nat_out.success)))
    print(json.dumps(base), flush=True)
    return rows, base


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", default="256,1024,4096,16384")
    p.add_argument("--scenes", default="cabinet:drawer_slide,cabinet:door_hinge,chest:lid_hinge")
    p.add_argument("--native-n", type=int, default=1024)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default="")
    p.add_argument("--full-pairs", action="store_true",
                   help="pair every object collision geom with every hand proxy")
    a = p.parse_args()
    batches = [int(x) for x in a.batches.split(",")]
    result = dict(device=config.device_name(), date=datetime.date.today().isoformat(),
                  host=platform.node(), cpus=os.cpu_count(), jax=jax.__version__,
                  mujoco=mujoco.__version__, full_pairs=a.full_pairs, scenes=[])
    for item in a.scenes.split(","):
        fixture, joint = item.split(":")
        rows, base = bench_scene(fixture, joint, batches, a.native_n, a.repeats, a.full_pairs)
        result["scenes"].append(dict(rows=rows, baseline=base))
    if a.out:
        with open(a.out, "w") as f:
            json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
