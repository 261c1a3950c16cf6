"""Builds the scene of every group of a trial set with the hull-plan cache pointed at one folder,
so that a machine that carries the folder (the GPU host: ``.stage/cache/hull_budget``) loads
each scene's contact-hull plan instead of searching for it (``sim/hull_merge.py``).

Usage (from the repository root):
  MUJOCO_GL=egl python benchmarks/stage_hull_plans.py --trialset-dir .trialset_xl \
      --assets mjcf_assets --cache .stage/cache/hull_budget

Prints how many plans the folder gained (the scenes whose plans were not there) and the build
time. Groups whose object is not under --assets are skipped. Plans are keyed by the compiled
meshes, the library versions and the source of ``hull_merge.py`` / ``convex.py``: remake them
after editing either.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trialset-dir", required=True, help="trial-set folder (group_*.npz)")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects")
    p.add_argument("--cache", required=True, help="hull-plan folder to fill")
    a = p.parse_args(argv)
    cache = pathlib.Path(a.cache)
    try:
        cache.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        print(f"--cache {cache}: cannot create it ({e}); name a writable folder",
              file=sys.stderr)
        return 2
    os.environ["CRAYON_JAX_HULL_CACHE"] = str(cache.resolve())
    from crayon_jax.eval import harness, trialset

    try:
        groups = trialset.load(a.trialset_dir)
    except FileNotFoundError as e:
        print(f"--trialset-dir: {e}", file=sys.stderr)
        return 2
    before = len(list(cache.glob("*.json")))
    t = time.perf_counter()
    built = skipped = 0
    for g in groups:
        if not (pathlib.Path(a.assets) / g.object_id).is_dir():
            skipped += 1
            continue
        harness.scene_of(g, a.assets)
        built += 1
    after = len(list(cache.glob("*.json")))
    print(f"{built} scenes built in {time.perf_counter() - t:.1f} s ({skipped} skipped: no "
          f"assets); {cache}: {before} -> {after} plans")
    return 0


if __name__ == "__main__":
    sys.exit(main())
