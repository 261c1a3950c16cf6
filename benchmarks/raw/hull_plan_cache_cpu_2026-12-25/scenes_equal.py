"""The scene of every `large` trial-set group built with the hull-plan cache off, cold or warm
(``CRAYON_JAX_HULL_CACHE``): hashes of both compiled models (MJB bytes) and the repairs, and
the seconds the 75 builds take. Run once per mode into one folder, then compare the files:

  M=benchmarks/raw/hull_plan_cache_cpu_2026-12-25
  CRAYON_JAX_HULL_CACHE=off python $M/scenes_equal.py off /tmp/h
  P=$PWD/.stage/cache/hull_budget  # empty first
  CRAYON_JAX_HULL_CACHE=$P python $M/scenes_equal.py cold /tmp/h
  CRAYON_JAX_HULL_CACHE=$P python $M/scenes_equal.py warm /tmp/h
  cmp /tmp/h/off.txt /tmp/h/cold.txt && cmp /tmp/h/off.txt /tmp/h/warm.txt && echo equal

An optional third argument is the assets root (default mjcf_assets); groups whose object is
not there are skipped (the GPU host's check, with one test split carried).
"""

import hashlib
import pathlib
import sys
import time

import mujoco
import numpy as np

from crayon_jax.eval import harness, trialset


def mjb(m: mujoco.MjModel) -> str:
    buf = np.zeros(mujoco.mj_sizeModel(m), np.uint8)
    mujoco.mj_saveModel(m, None, buf)
    return hashlib.sha256(buf.tobytes()).hexdigest()


mode, out = sys.argv[1], pathlib.Path(sys.argv[2])
root = pathlib.Path(sys.argv[3] if len(sys.argv) > 3 else "mjcf_assets")
out.mkdir(parents=True, exist_ok=True)
groups = trialset.load(".trialset_large")
t = time.perf_counter()
lines = []
for g in groups:
    if not (root / g.object_id).is_dir():
        continue
    sc = harness.scene_of(g, str(root))
    lines.append(f"{g.index} {mjb(sc.mj_model)} {mjb(sc.native_model)} {'|'.join(sc.hull_repairs)}")
print(f"{mode}: {len(lines)} scenes built in {time.perf_counter() - t:.1f} s")
(out / f"{mode}.txt").write_text("\n".join(lines) + "\n")
