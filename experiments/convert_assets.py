"""Convert a PartNet-Mobility dataset root into MJCF (`mjcf_assets/<id>/`, `manifest.json`).

    crayon-convert /work/shared/partnet_mobility --out mjcf_assets --workers 1
    crayon-convert ROOT --ids 7221 10040 --method parts --max-hulls 4   # a quick subset

Resumable: objects with a `record.json` are skipped unless --force (or --retry-skipped).
Runtime on this 2-core CPU: see mjcf_assets/README.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from crayon_jax.assets import convert, meshes


def parse_args(argv=None) -> argparse.Namespace:
    """Command-line arguments."""
    p = argparse.ArgumentParser(prog="crayon-convert", description=__doc__.split("\n")[0])
    p.add_argument("dataset_root", help="folder holding <id>/mobility.urdf")
    p.add_argument("--out", default="mjcf_assets", help="output root (default: mjcf_assets)")
    p.add_argument("--ids", nargs="*", default=None, help="only these object ids")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument("--force", action="store_true", help="redo finished objects")
    p.add_argument("--retry-skipped", action="store_true", help="redo skipped objects")
    p.add_argument("--method", choices=["hybrid", "coacd", "parts"], default="hybrid")
    p.add_argument("--max-hulls", type=int, default=meshes.HullConfig.max_hulls)
    p.add_argument("--cache-dir", default=None, help="hull cache (default <out>/.hull_cache)")
    p.add_argument("--no-stability", action="store_true",
                   help="skip the stability check (its MJX scene check included)")
    p.add_argument("--no-mjx-check", action="store_true",
                   help="skip the MJX scene check (each joint's scene, hand, default budget)")
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def main(argv=None) -> int:
    """Run the conversion; prints the counts.

    Exit code 2, with one ``error:`` line per problem and nothing written, when the input is
    wrong (``convert.check_inputs``: a missing root, one object's folder instead of the
    dataset root, unknown ids, a missing or category-less ``meta.json``).
    """
    a = parse_args(argv)
    problems = convert.check_inputs(a.dataset_root, a.ids)
    if problems:
        for line in problems:
            print(f"error: {line}", file=sys.stderr)
        return 2
    hull = dataclasses.replace(meshes.HullConfig(), method=a.method, max_hulls=a.max_hulls)
    cfg = convert.ConvertConfig(
        hull=hull, check_stability=not a.no_stability, cache_dir=a.cache_dir
    )
    scene_check = None
    if not a.no_mjx_check:
        from crayon_jax.sim.objects import check_mjx as scene_check
    man = convert.convert_dataset(
        a.dataset_root,
        a.out,
        cfg,
        ids=a.ids,
        workers=a.workers,
        force=a.force,
        retry_skipped=a.retry_skipped,
        progress=not a.no_progress,
        scene_check=scene_check,
    )
    print(f"{len(man['objects'])} objects in {Path(a.out) / 'manifest.json'}: {man['counts']}")
    by_cat: dict[str, dict[str, int]] = {}
    for rec in man["objects"].values():
        c = by_cat.setdefault(rec["category"] or "?", {})
        c[rec["status"]] = c.get(rec["status"], 0) + 1
    for cat, c in sorted(by_cat.items()):
        print(f"  {cat}: {c}")
    for oid, rec in man["objects"].items():
        if rec["status"] != "ok":
            reason = rec["skip_reason"] or _unstable_reason(rec)
            print(f"  {oid} {rec['category']}: {rec['status']}: {reason}")
    return 0


def _unstable_reason(rec: dict) -> str:
    st = rec.get("stability") or {}
    bad = [f"settle: {st['settle']['reason']}"] if not st.get("settle", {}).get("ok", True) else []
    bad += [f"{j}: {r['reason']}" for j, r in st.get("joints", {}).items() if not r["ok"]]
    bad += [f"mjx {j}: {r['reason']}" for j, r in (st.get("mjx") or {}).get("joints", {}).items()
            if not r["ok"]]
    return "; ".join(bad)


if __name__ == "__main__":
    sys.exit(main())
