"""MJX vs native MuJoCo on converted PartNet-Mobility objects: throughput and agreement.

Usage:
  python benchmarks/bench_partnet.py --assets mjcf_assets --ids 7221,40147 --batch 16384

Per object (first movable joint, finger grasp, strict preset, surface-sampled GT trials):
MJX compile time and trials/s at ``--batch``; native backend (``mujoco.rollout`` + contact
sensors, all host cores) trials/s on ``--native-n`` of the same trials; and on those trials the
agreement of the two engines (same success, same reason, |dq| difference).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import time

import jax
import mujoco
import numpy as np
from _timing import compile_and_time

from crayon_jax.sim import config, native, objects, policies, rollout


def bench_object(assets: str, oid: str, batch: int, native_n: int, repeats: int) -> dict:
    asset = objects.load_asset(assets, oid)
    joint = asset.joints[0]["name"]
    sc = objects.object_scene(asset, joint)
    samples = objects.link_surface_samples(sc)
    proto = config.get_preset("strict")
    trials = policies.batch(objects.surface_trial, jax.random.PRNGKey(int(oid) % 9973), batch,
                            sc, samples)
    fn = rollout.make_rollout_fn(sc, proto)
    out, compile_s, run_s = compile_and_time(fn.jitted, trials, repeats)
    n = min(native_n, batch)
    sub = jax.tree_util.tree_map(lambda x: x[:n], trials)
    nat_fn = native.make_native_rollout_fn(sc, proto)
    nat_fn(sub)
    t0 = time.perf_counter()
    nat = nat_fn(sub)
    native_s = time.perf_counter() - t0
    mj = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], out)
    dq = np.abs(np.asarray(nat.joint_delta) - mj.joint_delta)
    row = dict(
        object=oid, category=asset.category, joint=joint, pairs=sc.n_pairs, batch=batch,
        compile_s=compile_s, run_s=run_s, mjx_trials_per_s=batch / run_s,
        native_n=n, native_trials_per_s=n / native_s,
        mjx_success=float(np.mean(mj.success)), native_success=float(np.mean(nat.success)),
        success_agree=float(np.mean(np.asarray(nat.success) == mj.success)),
        reason_agree=float(np.mean(np.asarray(nat.reason) == mj.reason)),
        dq_abs_diff_p95=float(np.percentile(dq, 95)), dq_abs_diff_max=float(dq.max()),
    )
    print(json.dumps(row), flush=True)
    return row


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--assets", default="mjcf_assets")
    p.add_argument("--ids", default="7221,40147,100243,103498,8877,11178")
    p.add_argument("--batch", type=int, default=16384)
    p.add_argument("--native-n", type=int, default=1024)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--out", default="")
    a = p.parse_args()
    dev = jax.devices()[0]
    res = dict(device=dev.device_kind if dev.platform != "cpu" else f"cpu-{os.cpu_count()}core",
               date=datetime.date.today().isoformat(), cpus=os.cpu_count(),
               jax=jax.__version__, mujoco=mujoco.__version__, rows=[])
    for oid in a.ids.split(","):
        try:
            res["rows"].append(bench_object(a.assets, oid, a.batch, a.native_n, a.repeats))
        except Exception as e:  # one bad object is reported, not fatal
            print(json.dumps(dict(object=oid, error=f"{type(e).__name__}: {e}")), flush=True)
    rows = res["rows"]
    if rows:
        res["median_mjx_trials_per_s"] = float(np.median([r["mjx_trials_per_s"] for r in rows]))
        res["median_native_trials_per_s"] = float(
            np.median([r["native_trials_per_s"] for r in rows]))
        res["success_agree_pooled"] = float(
            np.sum([r["success_agree"] * r["native_n"] for r in rows])
            / np.sum([r["native_n"] for r in rows]))
        print(json.dumps({k: v for k, v in res.items() if k != "rows"}), flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(res, f, indent=1)


if __name__ == "__main__":
    main()
