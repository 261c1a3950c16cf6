"""MJX cost per converted object: compile time and step time of its scene with the hand.

  crayon-jax mjx-cost --assets mjcf_assets --ids 7221,40147 --batch 64
  nice -n 15 crayon-jax mjx-cost --resume --shuffle   # all objects, resumable

(``python -m experiments.mjx_cost`` is the same command.)

For each object's first movable joint (finger grasp, default pair budget) the jitted batched
trial (``rollout.make_rollout_fn``) is lowered and compiled cold: ``compile_s`` is wall clock,
``compile_cpu_s`` the CPU time of this process (what a shared machine inflates least); no
persistent compile cache. It then runs once on ``--batch`` surface-sampled GT trials
(``step_s`` = run time / (batch x steps)). Results go into each object's manifest record
(``mjx_cost``, via ``assets.manifest.update_record``, with the ``settings`` they were measured
under) and ``<out>/mjx_cost.json``. ``--resume`` skips objects whose record already holds a
cost for the same settings. The summary (median, p90, max) covers every record measured under
the current settings, so a resumed sweep reports the whole distribution.
"""

from __future__ import annotations

import json
import os
import pathlib
import time

from experiments import _cli

# Bump when the measured program changes in a way that makes old numbers incomparable.
# 3: hull normals fixed, shared hull kernels (sim/mjx_patch.py); 4: no mjx.forward before the scan
# 5: contact-pair budget (SimConfig.max_link_hulls / max_parent_hulls, sim/hull_merge.py)
# 6: the rollout scans a vmapped step (lax.scan(vmap(step))): the step is traced once
COST_VERSION = 6


def settings_of(batch: int, device: str, hull_buckets: int, budget: tuple[int, int]) -> dict:
    """The settings an ``mjx_cost`` record is keyed by (resume and summary match on them)."""
    return dict(version=COST_VERSION, batch=batch, device=device, hull_buckets=hull_buckets,
                hull_budget=list(budget))


def summarize(assets: str, settings: dict) -> dict:
    """Compile-time distribution over all records measured under ``settings``."""
    import numpy as np

    rows = []
    for rec_path in sorted(pathlib.Path(assets).glob("*/record.json")):
        cost = json.loads(rec_path.read_text()).get("mjx_cost") or {}
        if cost.get("settings") == settings:
            rows.append(cost)
    if not rows:
        return dict(n=0)
    c = np.array([r["compile_s"] for r in rows])
    cpu = np.array([r.get("compile_cpu_s", np.nan) for r in rows])
    return dict(n=len(rows), compile_s_median=float(np.median(c)),
                compile_s_p90=float(np.percentile(c, 90)), compile_s_max=float(c.max()),
                compile_s_min=float(c.min()), within_60s=int(np.sum(c <= 60)),
                compile_cpu_s_median=float(np.median(cpu)),
                compile_cpu_s_p90=float(np.percentile(cpu, 90)),
                compile_cpu_s_max=float(cpu.max()),
                pairs_median=float(np.median([r["n_pairs"] for r in rows])),
                pairs_max=int(max(r["n_pairs"] for r in rows)), settings=settings)


def main(argv=None) -> None:
    p = _cli.Parser(description="MJX compile/step cost per converted object")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects' folder (each "
                   "object's manifest record gets its cost)")
    _cli.add_list(p, "--ids", help="subset of objects (default: every converted object)")
    p.add_argument("--batch", type=int, default=64, help="trials per compiled batch")
    p.add_argument("--hull-buckets", type=int, default=None,
                   help="SimConfig.hull_buckets (default: the preset's; 0 = MJX per-hull kernels)")
    p.add_argument("--shuffle", action="store_true",
                   help="visit objects in a fixed random order (a partial sweep stays unbiased)")
    p.add_argument("--resume", action="store_true",
                   help="skip objects already measured under the same settings")
    p.add_argument("--out", default="runs/mjx_cost", help="folder for mjx_cost.json")
    a = p.parse_args(argv)
    _cli.check_dir(a.assets, "--assets", "convert objects with crayon-jax convert")
    _cli.check_writable(a.out)
    ids = _cli.check_assets(a.assets, a.ids) if a.ids else None


    import jax
    import numpy as np

    from crayon_jax.assets import manifest
    from crayon_jax.sim import config, partnet, rollout, samplers

    ids = ids or partnet.list_assets(a.assets)
    if a.shuffle:
        ids = [ids[i] for i in np.random.default_rng(0).permutation(len(ids))]
    base = config.get_preset("strict")
    buckets = base.sim.hull_buckets if a.hull_buckets is None else a.hull_buckets
    proto = base.with_sim(hull_buckets=buckets)
    dev = jax.devices()[0]
    device = dev.device_kind if dev.platform != "cpu" else "cpu"
    settings = settings_of(a.batch, device, buckets,
                           (proto.sim.max_link_hulls, proto.sim.max_parent_hulls))
    rows, t_start = [], time.perf_counter()
    for k, oid in enumerate(ids):
        try:
            asset = partnet.load_asset(a.assets, oid)
            if a.resume and (asset.record.get("mjx_cost") or {}).get("settings") == settings:
                continue
            joint = asset.joints[0]["name"]
            sc = partnet.object_scene(asset, joint, sim=proto.sim)
            trials = samplers.batch(partnet.surface_trial, jax.random.PRNGKey(0), a.batch, sc,
                                    partnet.link_surface_samples(sc, n=512))
            fn = rollout.make_rollout_fn(sc, proto)
            t0, c0 = time.perf_counter(), time.process_time()
            compiled = fn.jitted.lower(trials).compile()
            compile_s = time.perf_counter() - t0
            compile_cpu_s = time.process_time() - c0
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(trials))
            run_s = time.perf_counter() - t0
            cost = dict(compile_s=compile_s, compile_cpu_s=compile_cpu_s,
                        step_s=run_s / (a.batch * proto.sim.total_steps),
                        trial_s=run_s / a.batch, batch=a.batch, device=device,
                        n_pairs=sc.n_pairs, joint=joint, jax=jax.__version__,
                        xla_flags=os.environ.get("XLA_FLAGS", ""),
                        date=time.strftime("%Y-%m-%d"), settings=settings)
            manifest.update_record(a.assets, oid, mjx_cost=cost)
            rows.append(dict(object=oid, category=asset.category, **cost))
            print(json.dumps(dict(i=k + 1, of=len(ids),
                                  elapsed_s=round(time.perf_counter() - t_start, 1),
                                  **{x: v for x, v in rows[-1].items() if x != "settings"})),
                  flush=True)
        except Exception as e:  # reported, the run goes on
            print(json.dumps(dict(object=oid, error=f"{type(e).__name__}: {e}")), flush=True)
    summary = summarize(a.assets, settings)
    print(json.dumps(summary), flush=True)
    out = pathlib.Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "mjx_cost.json").write_text(json.dumps(dict(summary=summary, rows=rows), indent=1))


if __name__ == "__main__":
    main()
