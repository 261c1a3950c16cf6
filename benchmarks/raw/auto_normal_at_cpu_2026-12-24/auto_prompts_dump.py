"""The automatic level-(d) prompts (``prompts.auto.auto_prompt`` with the saved scorer) of every
view of the `large` trial set, written to an .npz, with the time spent in ``auto_prompt``; run
once per code version and compare the files (``--compare A B``).

Run from the repository root (cpu-2core):
  MUJOCO_GL=egl python benchmarks/raw/auto_normal_at_cpu_2026-12-24/auto_prompts_dump.py OUT.npz
  python benchmarks/raw/auto_normal_at_cpu_2026-12-24/auto_prompts_dump.py --compare A.npz B.npz
"""

import sys
import time

import numpy as np

if sys.argv[1] == "--compare":
    a, b = np.load(sys.argv[2]), np.load(sys.argv[3])
    for k in ("contact_px", "up_px", "forward_px", "move_px"):
        same = np.all(a[k] == b[k], axis=-1)
        print(k, "equal on", int(same.sum()), "of", len(same))
    print("auto_prompt seconds:", float(a["seconds"]), "->", float(b["seconds"]))
    sys.exit(0)

from crayon_jax.eval import harness, trialset  # noqa: E402
from crayon_jax.prompts import auto  # noqa: E402

scorer, _ = auto.scorer_from_arrays(np.load("runs/auto_scorer.npz"))
out = {k: [] for k in ("contact_px", "up_px", "forward_px", "move_px")}
spent = 0.0
for g in trialset.load(".trialset_large"):
    if not g.n:
        continue
    view = harness.make_view(g, harness.render_group(harness.scene_of(g, "mjcf_assets"), g), "d")
    for i in range(view.n):
        if not view.part_mask[i].any():
            continue
        t = time.perf_counter()
        pr = auto.auto_prompt(scorer, view.depth[i], np.asarray(view.camera.K[i]),
                              view.part_mask[i])
        spent += time.perf_counter() - t
        for k in out:
            out[k].append(np.asarray(getattr(pr, k)))
np.savez(sys.argv[1], seconds=spent, **{k: np.stack(v) for k, v in out.items()})
print(len(out["contact_px"]), "prompts;", round(spent, 1), "s in auto_prompt")
