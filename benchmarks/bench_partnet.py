"""MJX vs native MuJoCo on converted PartNet-Mobility objects: throughput and agreement.

Usage:
  python benchmarks/bench_partnet.py --assets mjcf_assets --ids 7221,40147 --batch 16384
  ... --hull-buckets 1,0 --variant-ids 7221   # also MJX's per-hull kernels (0) on 7221
  ... --budgets 2:2,0:0                       # pair budgets (link:parent hulls; 0:0 = all)
  ... --mjx-line-contacts                      # SimConfig.mjx_line_contacts on every variant
  ... --finger-proxy capsule                   # capsule finger pads (2 contacts a pair, not 4)

Per object (first movable joint, finger grasp, strict preset, surface-sampled GT trials):
MJX compile time and trials/s at ``--batch``; native backend (``mujoco.rollout`` + contact
sensors, all host cores) trials/s on ``--native-n`` of the same trials; and on those trials the
agreement of the two engines (same success, same reason, |dq| difference). ``--hull-buckets``
lists ``SimConfig.hull_buckets`` variants and ``--budgets`` contact-pair budgets
(``SimConfig.max_link_hulls:max_parent_hulls``): the first of each is the headline (and the one
compared with native); the others are timed too (MJX only), on ``--variant-ids`` only.
``--finger-proxy`` builds every scene, MJX and native, with that finger collision proxy
(``HandParams.finger_proxy``; ``benchmarks/hand_proxy.py`` measures what it does to GT
success).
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

from crayon_jax.sim import config, hand, native, partnet, rollout, samplers


def bench_object(assets: str, oid: str, batch: int, native_n: int, repeats: int,
                 buckets: list[int], budgets: list[tuple[int, int]],
                 line_contacts: bool = False, finger_proxy: str = "box") -> dict:
    """One object: MJX compile/throughput per variant, native throughput, agreement."""
    asset = partnet.load_asset(assets, oid)
    joint = asset.joints[0]["name"]
    base = config.get_preset("strict").with_sim(mjx_line_contacts=line_contacts)
    runs = [(buckets[0], budgets[0])] + [(k, budgets[0]) for k in buckets[1:]] + [
        (buckets[0], b) for b in budgets[1:]]
    variants = []
    for k, (nl, npar) in runs:
        proto = base.with_sim(hull_buckets=k, max_link_hulls=nl, max_parent_hulls=npar)
        sc_v = partnet.object_scene(asset, joint, sim=proto.sim,
                                    hand=hand.HandParams(finger_proxy=finger_proxy))
        if not variants:  # the headline: its scene's trials are the ones every variant runs
            sc, head_proto = sc_v, proto
            trials = samplers.batch(partnet.surface_trial, jax.random.PRNGKey(int(oid) % 9973),
                                    batch, sc, partnet.link_surface_samples(sc))
        fn = rollout.make_rollout_fn(sc_v, proto)
        res, compile_s, run_s = compile_and_time(fn.jitted, trials, repeats)
        if not variants:
            out = res
        variants.append(dict(hull_buckets=k, max_link_hulls=nl, max_parent_hulls=npar,
                             pairs=sc_v.n_pairs, pair_hulls=sc_v.pair_hulls(),
                             compile_s=compile_s, run_s=run_s, mjx_trials_per_s=batch / run_s))
        print(json.dumps(dict(object=oid, **variants[-1])), flush=True)
    n = min(native_n, batch)
    sub = jax.tree_util.tree_map(lambda x: x[:n], trials)
    nat_fn = native.make_native_rollout_fn(sc, head_proto)
    nat_fn(sub)
    t0 = time.perf_counter()
    nat = nat_fn(sub)
    native_s = time.perf_counter() - t0
    mj = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], out)
    dq = np.abs(np.asarray(nat.joint_delta) - mj.joint_delta)
    head = variants[0]
    row = dict(
        object=oid, category=asset.category, joint=joint, pairs=sc.n_pairs, batch=batch,
        hull_buckets=head["hull_buckets"], max_link_hulls=head["max_link_hulls"],
        max_parent_hulls=head["max_parent_hulls"], mjx_line_contacts=line_contacts,
        finger_proxy=finger_proxy,
        compile_s=head["compile_s"], run_s=head["run_s"],
        mjx_trials_per_s=head["mjx_trials_per_s"], variants=variants,
        native_n=n, native_trials_per_s=n / native_s,
        mjx_success=float(np.mean(mj.success)), native_success=float(np.mean(nat.success)),
        success_agree=float(np.mean(np.asarray(nat.success) == mj.success)),
        reason_agree=float(np.mean(np.asarray(nat.reason) == mj.reason)),
        dq_abs_diff_p50=float(np.percentile(dq, 50)), dq_abs_diff_p95=float(np.percentile(dq, 95)),
        dq_abs_diff_max=float(dq.max()), dq_within_0p01=float(np.mean(dq <= 0.01)),
    )
    print(json.dumps({k: v for k, v in row.items() if k != "variants"}), flush=True)
    return row


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--assets", default="mjcf_assets")
    p.add_argument("--ids", default="7221,40147,100243,103498,8877,11178")
    p.add_argument("--batch", type=int, default=16384)
    p.add_argument("--native-n", type=int, default=1024)
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--hull-buckets", default="1",
                   help="comma list of SimConfig.hull_buckets variants (first = headline)")
    p.add_argument("--budgets", default="",
                   help="comma list of link:parent hull budgets (first = headline; default: "
                        "the preset's)")
    p.add_argument("--variant-ids", default="",
                   help="objects on which the other variants run too (default: all)")
    p.add_argument("--mjx-line-contacts", action="store_true",
                   help="SimConfig.mjx_line_contacts (mjx_patch.edge_as_points) on MJX")
    p.add_argument("--finger-proxy", default="box", choices=("box", "capsule"),
                   help="HandParams.finger_proxy of every scene (default: the hand's)")
    p.add_argument("--out", default="")
    a = p.parse_args()
    res = dict(device=config.device_name(),
               date=datetime.date.today().isoformat(), cpus=os.cpu_count(),
               jax=jax.__version__, mujoco=mujoco.__version__, rows=[])
    buckets = [int(k) for k in a.hull_buckets.split(",")]
    sim0 = config.get_preset("strict").sim
    budgets = [tuple(int(x) for x in b.split(":")) for b in a.budgets.split(",") if b] or [
        (sim0.max_link_hulls, sim0.max_parent_hulls)]
    vids = set(a.variant_ids.split(",")) if a.variant_ids else None
    for oid in a.ids.split(","):
        try:
            every = vids is None or oid in vids
            res["rows"].append(bench_object(a.assets, oid, a.batch, a.native_n, a.repeats,
                                            buckets if every else buckets[:1],
                                            budgets if every else budgets[:1],
                                            a.mjx_line_contacts, a.finger_proxy))
        except Exception as e:  # one bad object is reported, not fatal
            print(json.dumps(dict(object=oid, error=f"{type(e).__name__}: {e}")), flush=True)
        _summarize(res)
        if a.out:  # after every object, so a run stopped at its time limit keeps its rows
            with open(a.out, "w") as f:
                json.dump(res, f, indent=1)
    print(json.dumps({k: v for k, v in res.items() if k != "rows"}), flush=True)


def _summarize(res: dict) -> None:
    rows = res["rows"]
    if not rows:
        return
    med = lambda k: float(np.median([r[k] for r in rows]))  # noqa: E731
    res.update(
        n_objects=len(rows), median_mjx_trials_per_s=med("mjx_trials_per_s"),
        median_native_trials_per_s=med("native_trials_per_s"), median_compile_s=med("compile_s"),
        median_speedup=float(np.median([r["mjx_trials_per_s"] / r["native_trials_per_s"]
                                        for r in rows])),
        success_agree_pooled=float(np.sum([r["success_agree"] * r["native_n"] for r in rows])
                                   / np.sum([r["native_n"] for r in rows])),
        dq_within_0p01_pooled=float(np.sum([r["dq_within_0p01"] * r["native_n"] for r in rows])
                                    / np.sum([r["native_n"] for r in rows])))


if __name__ == "__main__":
    main()
