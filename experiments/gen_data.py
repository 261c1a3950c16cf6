"""Generate (or resume) a training dataset from a named config.

  python -m experiments.gen_data --config debug --out runs/data_debug
  python -m experiments.gen_data --config paper --assets mjcf_assets --out runs/data_paper

Finished shards are skipped, so re-running the same command resumes an interrupted run. The
summary (samples per category and split, yield, reason counts) is printed and written to
``<out>/summary.json``.
"""

from __future__ import annotations

import argparse
import json

from experiments._env import enable_compile_cache, setup_gl


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="crayon_jax dataset generation")
    p.add_argument("--config", default="debug", help="named data config (debug, paper)")
    p.add_argument("--out", default=None, help="dataset folder (default runs/data_<config>)")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects (partnet configs)")
    p.add_argument("--backend", default=None, help="override: auto | mjx | native")
    p.add_argument("--target", type=int, default=None, help="override target_samples")
    p.add_argument("--max-jobs", type=int, default=None)
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--workers", type=int, default=None, help="override: jobs run at once")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--log-jobs", action="store_true", help="one line per finished job")
    a = p.parse_args(argv)
    setup_gl()
    enable_compile_cache()  # $CRAYON_JAX_COMPILE_CACHE=off disables it

    from crayon_jax.data.config import get_config
    from crayon_jax.data.generate import generate

    over = {k: v for k, v in (("backend", a.backend), ("target_samples", a.target),
                              ("seed", a.seed), ("workers", a.workers)) if v is not None}
    cfg = get_config(a.config, **over)
    out = a.out or f"runs/data_{cfg.name}"
    summary = generate(cfg, out, assets_root=a.assets, progress=not a.no_progress,
                       max_jobs=a.max_jobs, log_jobs=a.log_jobs)
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
