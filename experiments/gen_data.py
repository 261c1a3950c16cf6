"""Generate (or resume) a training dataset from a named config.

  crayon-jax gen-data --config debug64 --out runs/data_debug64    # fixtures, ~20 s CPU
  crayon-jax gen-data --config paper --assets mjcf_assets --out runs/data_paper
  crayon-jax gen-data --config cpu --set workers=1 target_samples=500   # any DataConfig field

Finished shards are skipped, so re-running the same command resumes an interrupted run. The
summary (samples per category and split, yield, reason counts) is printed and written to
``<out>/summary.json``. (``python -m experiments.gen_data`` is the same command.)
"""

from __future__ import annotations

import contextlib
import io
import json

from experiments import _cli
from experiments._env import enable_compile_cache


def main(argv=None) -> None:
    p = _cli.Parser(description=__doc__.split("\n\n")[0])
    from crayon_jax.data import config as dc

    _cli.add_config(p, dc.CONFIGS, "debug", "data config")
    p.add_argument("--out", default=None, help="dataset folder (default runs/data_<config>)")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects (partnet configs)")
    _cli.add_choice(p, "--backend", ("auto", "mjx", "native"), help="override the config's "
                    "backend")
    p.add_argument("--target", type=int, default=None, help="override target_samples")
    p.add_argument("--max-jobs", type=int, default=None, help="stop after this many jobs")
    p.add_argument("--seed", type=int, default=None, help="override seed")
    p.add_argument("--workers", type=int, default=None, help="override: jobs run at once")
    _cli.add_set(p, "DataConfig", "views_per_job=8 objects=cabinet")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--log-jobs", action="store_true", help="one line per finished job")
    a = p.parse_args(argv)
    over = _cli.overrides(dc.DataConfig, a.set, "data config", backend=a.backend,
                          target_samples=a.target, seed=a.seed, workers=a.workers)
    with _cli.user_errors("--config/--set"):
        cfg = dc.get_config(a.config, **over)
    out = _cli.check_writable(a.out or f"runs/data_{cfg.name}")
    if cfg.source == "partnet":
        _cli.check_dir(a.assets, "--assets", "convert objects first (crayon-jax convert "
                       "../shared/partnet_mobility --out mjcf_assets)")
    enable_compile_cache()  # $CRAYON_JAX_COMPILE_CACHE=off disables it

    from crayon_jax.data.generate import generate, plan_jobs

    if cfg.source == "partnet" and cfg.objects:
        from crayon_jax.sim import partnet

        have = set(partnet.list_assets(a.assets))
        if not have & set(cfg.objects):
            _cli.fail(f"--assets {a.assets}: none of the {len(cfg.objects)} objects of data "
                      f"config {cfg.name!r} is converted there; convert them with crayon-jax "
                      f"convert ../shared/partnet_mobility --out {a.assets}")
    # unknown fixtures, no object of the split, ...: found before any job runs (quietly:
    # generate plans again and names the objects it skips)
    with _cli.user_errors(f"--config {cfg.name}"), contextlib.redirect_stdout(io.StringIO()):
        plan_jobs(cfg, a.assets)
    summary = generate(cfg, out, assets_root=a.assets, progress=not a.no_progress,
                       max_jobs=a.max_jobs, log_jobs=a.log_jobs)
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
