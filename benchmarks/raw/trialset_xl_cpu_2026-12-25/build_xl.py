"""How `.trialset_xl` was built (session 28, cpu-2core, tree 40de1c6..c611238, 2026-12-25):
``MUJOCO_GL=egl nice -n 5 .venv/bin/python build_xl.py`` from the repository root, 26.8 min.
The same build as ``crayon-jax eval --trialset xl --trialset-dir .trialset_xl ...
--trialset-workers 2`` without its oracle sweep. Output: build_summary.txt."""

import time

from crayon_jax.eval import trialset

if __name__ == "__main__":
    t = time.time()
    s = trialset.build(trialset.get_config("xl"), ".trialset_xl", "mjcf_assets", progress=True,
                       workers=2)
    print({k: v for k, v in s.items() if k != "failed"}, s.get("failed"))
    print("build s", time.time() - t)
