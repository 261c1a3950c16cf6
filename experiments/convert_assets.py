"""Convert a PartNet-Mobility dataset root into MJCF (`mjcf_assets/<id>/`, `manifest.json`).

    crayon-jax convert ../shared/partnet_mobility --out mjcf_assets --workers 1
    crayon-jax convert ROOT --ids 7221,10040 --method parts --max-hulls 4   # a quick subset

Resumable: objects with a `record.json` are skipped unless --force (or --retry-skipped).
Exit code 0 when every requested object converted (status ok), 1 when some did not, 2 for a
bad input (nothing written). Runtime on this 2-core CPU: see mjcf_assets/README.md.
(``crayon-convert`` is the same command.)
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from experiments import _cli


def parse_args(argv=None) -> argparse.Namespace:
    """Command-line arguments."""
    p = _cli.Parser(prog="crayon-convert", description=__doc__.split("\n")[0])
    from crayon_jax.assets import meshes

    p.add_argument("dataset_root", help="folder holding <id>/mobility.urdf")
    p.add_argument("--out", default="mjcf_assets", help="output root")
    _cli.add_list(p, "--ids", help="only these object ids (default: all)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes")
    p.add_argument("--force", action="store_true", help="redo finished objects")
    p.add_argument("--retry-skipped", action="store_true", help="redo skipped objects")
    _cli.add_choice(p, "--method", ("hybrid", "coacd", "parts"), "hybrid",
                    help="convex decomposition", what="hull method")
    p.add_argument("--max-hulls", type=int, default=meshes.HullConfig.max_hulls,
                   help="most convex hulls per link")
    p.add_argument("--cache-dir", default=None, help="hull cache (default <out>/.hull_cache)")
    p.add_argument("--no-stability", action="store_true",
                   help="skip the stability check (its MJX scene check included)")
    p.add_argument("--no-mjx-check", action="store_true",
                   help="skip the MJX scene check (each joint's scene, hand, default budget)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def main(argv=None) -> int:
    """Run the conversion; prints the counts.

    Exit code 2, with one ``error:`` line per problem and nothing written, when the input is
    wrong (``convert.check_inputs``: a missing root, one object's folder instead of the
    dataset root, unknown ids, a missing or category-less ``meta.json``).
    """
    a = parse_args(argv)
    from crayon_jax.assets import convert, meshes, stability

    ids = a.ids or None
    problems = convert.check_inputs(a.dataset_root, ids)
    if problems:
        for line in problems:
            print(f"{_cli.prog_name()}: error: {line}", file=sys.stderr)
        return 2
    _cli.check_writable(a.out)
    hull = dataclasses.replace(meshes.HullConfig(), method=a.method, max_hulls=a.max_hulls)
    cfg = convert.ConvertConfig(
        hull=hull, check_stability=not a.no_stability, cache_dir=a.cache_dir
    )
    scene_check = None
    if not a.no_mjx_check:
        scene_check = _cli.check_mjx_quietly
    man = convert.convert_dataset(
        a.dataset_root,
        a.out,
        cfg,
        ids=ids,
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
            reason = rec["skip_reason"] or stability.unstable_reason(rec)
            print(f"  {oid} {rec['category']}: {rec['status']}: {reason}")
    asked = ids if ids is not None else list(man["objects"])
    bad = [i for i in asked if man["objects"].get(i, {}).get("status") != "ok"]
    if bad:
        print(f"{_cli.prog_name()}: {len(bad)} of {len(asked)} objects did not convert "
              f"(status not ok): {', '.join(bad[:20])}{' ...' if len(bad) > 20 else ''}",
              file=sys.stderr)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
