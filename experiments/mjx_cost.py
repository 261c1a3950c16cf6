"""MJX cost per converted object: compile time and step time of its scene with the hand.

  python -m experiments.mjx_cost --assets mjcf_assets --ids 7221,40147 --batch 64

For each object's first movable joint (finger grasp, default pair budget) the jitted batched
trial (``rollout.make_rollout_fn``) is lowered and compiled (``compile_s``), then run once on
``--batch`` surface-sampled GT trials (``step_s`` = run time / (batch x steps)). Results go into
each object's manifest record (``mjx_cost``, via ``assets.manifest.update_record``) and
``<out>/mjx_cost.json``; a summary (median, p90) is printed.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="MJX compile/step cost per converted object")
    p.add_argument("--assets", default="mjcf_assets")
    p.add_argument("--ids", default="", help="comma-separated subset (default: all ok)")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--out", default="runs/mjx_cost")
    a = p.parse_args(argv)

    import jax
    import numpy as np

    from crayon_jax.assets import manifest
    from crayon_jax.sim import config, objects, policies, rollout

    ids = a.ids.split(",") if a.ids else objects.list_assets(a.assets)
    proto = config.get_preset("strict")
    dev = jax.devices()[0]
    device = dev.device_kind if dev.platform != "cpu" else "cpu"
    rows = []
    for oid in ids:
        try:
            asset = objects.load_asset(a.assets, oid)
            joint = asset.joints[0]["name"]
            sc = objects.object_scene(asset, joint)
            trials = policies.batch(objects.surface_trial, jax.random.PRNGKey(0), a.batch, sc,
                                    objects.link_surface_samples(sc, n=512))
            fn = rollout.make_rollout_fn(sc, proto)
            t0 = time.perf_counter()
            compiled = fn.jitted.lower(trials).compile()
            compile_s = time.perf_counter() - t0
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(trials))
            run_s = time.perf_counter() - t0
            cost = dict(compile_s=compile_s, step_s=run_s / (a.batch * proto.sim.total_steps),
                        trial_s=run_s / a.batch, batch=a.batch, device=device,
                        n_pairs=sc.n_pairs, joint=joint)
            manifest.update_record(a.assets, oid, mjx_cost=cost)
            rows.append(dict(object=oid, category=asset.category, **cost))
            print(json.dumps(rows[-1]), flush=True)
        except Exception as e:  # reported, the run goes on
            print(json.dumps(dict(object=oid, error=f"{type(e).__name__}: {e}")), flush=True)
    if rows:
        c = np.array([r["compile_s"] for r in rows])
        summary = dict(n=len(rows), compile_s_median=float(np.median(c)),
                       compile_s_p90=float(np.percentile(c, 90)), compile_s_max=float(c.max()),
                       pairs_median=float(np.median([r["n_pairs"] for r in rows])))
        print(json.dumps(summary))
        out = pathlib.Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "mjx_cost.json").write_text(json.dumps(dict(summary=summary, rows=rows), indent=1))


if __name__ == "__main__":
    main()
