"""Batched automatic prompts (``prompts.auto.make_auto_prompter``, one jitted scorer call a
group) against the per-view ``auto_prompt`` (eager scorer) and against session 26's stored
prompts of every view of the `large` trial set, with the time each takes.

Run from the repository root (cpu-2core):
  MUJOCO_GL=egl python benchmarks/raw/auto_batched_cpu_2026-12-25/auto_batched_compare.py
"""

import time

import numpy as np

from crayon_jax.eval import harness, trialset
from crayon_jax.prompts import auto

KEYS = ("contact_px", "up_px", "forward_px", "move_px")
scorer, _ = auto.scorer_from_arrays(np.load("runs/auto_scorer.npz"))
prompter = auto.make_auto_prompter(scorer)
eager = {k: [] for k in KEYS}
batched = {k: [] for k in KEYS}
t_eager = t_batched = 0.0
for g in trialset.load(".trialset_large"):
    if not g.n:
        continue
    view = harness.make_view(g, harness.render_group(harness.scene_of(g, "mjcf_assets"), g), "d")
    K = np.asarray(view.camera.K)
    t = time.perf_counter()
    pr, seen = prompter(view.depth, K, view.part_mask)
    t_batched += time.perf_counter() - t
    assert np.array_equal(seen, view.part_mask.any(axis=(1, 2)))
    for i in np.nonzero(seen)[0]:
        t = time.perf_counter()
        one = auto.auto_prompt(scorer, view.depth[i], K[i], view.part_mask[i])
        t_eager += time.perf_counter() - t
        for k in KEYS:
            eager[k].append(np.asarray(getattr(one, k)))
            batched[k].append(np.asarray(getattr(pr, k))[i])
old = np.load("benchmarks/raw/auto_normal_at_cpu_2026-12-24/auto_prompts_normal_at.npz")
for k in KEYS:
    e, b = np.stack(eager[k]), np.stack(batched[k])
    print(f"{k}: batched == per-view on {int(np.all(e == b, -1).sum())} of {len(e)}; "
          f"== session 26's on {int(np.all(old[k] == b, -1).sum())} of {len(old[k])}")
print(f"seconds: per-view auto_prompt {t_eager:.1f}, batched prompter {t_batched:.1f} "
      f"(first-call compiles included)")
