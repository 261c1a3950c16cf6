"""The finger collision proxy (``HandParams.finger_proxy``: ``box``, the default, or
``capsule``) on a trial set's GT poses: success and reasons per proxy, on native MuJoCo.

MJX's cost grows with the contacts it evaluates every step, and a capsule-vs-hull pair gives
2 contacts where a box-vs-hull pair gives 4 (``sim/hand.py``), so capsule fingers are the
cheapest lever on ``partnet_speedup_vs_mujoco``; this measures what they do to the outcomes
first. Each group's scene is built once per proxy (``partnet.object_scene(..., hand=...)``)
and its trials (the stored, validated GT poses: the oracle's answers) are rolled out under
``--preset``. The GT poses were chosen robust with box fingers, so the comparison favours
the box: a capsule loss here is an upper bound on what re-validated poses would lose.

Usage (repository root):
  python benchmarks/hand_proxy.py --trialset-dir .trialset_large --assets mjcf_assets \
      [--proxies box,capsule] [--preset strict_clear] [--groups N] [--threads 2] \
      [--out FILE.json]
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import time
from pathlib import Path

import numpy as np

os.environ.setdefault("JAX_PLATFORMS", "cpu")


def run_group(group, assets: str, proxy: str, preset: str, threads: int) -> dict:
    """One group's GT trials under one finger proxy: ``success [n]``, ``reason [n]`` and the
    scene's contact pairs and contact slots."""
    import jax

    from crayon_jax.sim import config as sim_config
    from crayon_jax.sim import hand, native, partnet

    scene = partnet.object_scene(partnet.load_asset(assets, group.object_id), group.joint,
                                 scale=group.scale, hand=hand.HandParams(finger_proxy=proxy))
    fn = native.make_native_rollout_fn(scene, sim_config.get_preset(preset), threads=threads)
    out = jax.tree_util.tree_map(np.asarray, fn(group.trials))
    return dict(success=out.success.astype(bool), reason=out.reason.astype(int),
                pairs=int(scene.n_pairs))


def summarize(groups, results: dict, proxies: list[str]) -> dict:
    """Success per proxy (all, per split, per category), agreement with the first proxy,
    reason counts."""
    from crayon_jax import constants

    out = {}
    base = proxies[0]
    for p in proxies:
        succ = np.concatenate([results[g.index][p]["success"] for g in groups])
        reason = np.concatenate([results[g.index][p]["reason"] for g in groups])
        split = np.concatenate([[g.split] * g.n for g in groups])
        cat = np.concatenate([[g.category] * g.n for g in groups])
        ref = np.concatenate([results[g.index][base]["success"] for g in groups])
        out[p] = dict(
            trials=int(len(succ)), success=float(succ.mean()),
            by_split={s: float(succ[split == s].mean()) for s in sorted(set(split))},
            by_category={c: [int(succ[cat == c].sum()), int((cat == c).sum())]
                         for c in sorted(set(cat))},
            agree_with_first=float((succ == ref).mean()),
            only_this=int((succ & ~ref).sum()), only_first=int((~succ & ref).sum()),
            reasons=dict(collections.Counter(constants.REASONS[r] for r in reason)),
            pairs_median=float(np.median([results[g.index][p]["pairs"] for g in groups])))
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trialset-dir", required=True, help="a built eval trial set")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects")
    p.add_argument("--proxies", default="box,capsule", help="comma list of finger proxies")
    p.add_argument("--preset", default="strict_clear", help="protocol preset")
    p.add_argument("--groups", type=int, default=0, help="only the first N non-empty groups")
    p.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="rollout threads")
    p.add_argument("--out", help="write the summary (JSON)")
    a = p.parse_args(argv)

    from crayon_jax.eval import trialset

    if not Path(a.trialset_dir).is_dir():
        raise SystemExit(f"hand_proxy: --trialset-dir {a.trialset_dir}: no such folder; build "
                         "one with crayon-jax eval --trialset NAME --trialset-dir DIR")
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text("")  # writable before the rollouts
    proxies = a.proxies.split(",")
    groups = [g for g in trialset.load(a.trialset_dir) if g.n > 0]
    if a.groups:
        groups = groups[:a.groups]
    results, t0 = {}, time.perf_counter()
    for i, g in enumerate(groups):
        results[g.index] = {px: run_group(g, a.assets, px, a.preset, a.threads)
                            for px in proxies}
        line = " ".join(f"{px} {results[g.index][px]['success'].mean():.2f}" for px in proxies)
        print(f"[{i + 1}/{len(groups)}] group {g.index} {g.object_id} {g.category} "
              f"n={g.n}: {line} ({time.perf_counter() - t0:.0f} s)", flush=True)
    summary = dict(trialset=a.trialset_dir, preset=a.preset, groups=len(groups),
                   proxies=summarize(groups, results, proxies))
    print(json.dumps(summary, indent=1))
    if a.out:
        Path(a.out).write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
