"""Train a named config on a dataset folder; checkpoint, resume, write a summary JSON.

  python -m experiments.gen_data --config debug --out runs/data_debug64   # >= 64 samples:
      # (debug with views_per_job=12 keep_per_view=4; see tests/conftest.py DEBUG_64)
  python -m experiments.train --config debug --data runs/data_debug64 --out runs/train_debug

The summary (losses per logged step, first/last terms, exact-answer rate of greedy constrained
decoding on the training samples, timings) is printed and written to ``<out>/summary.json``.
The state is saved to ``<out>/ckpt.npz`` every ``ckpt_every`` steps (``--ckpt-every``) and at
the end; the same command run again goes on from the last checkpoint (``--fresh`` deletes it
first).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from experiments._env import enable_compile_cache, write_atomic


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="crayon_jax training (resumes from <out>/ckpt.npz)")
    p.add_argument("--config", default="debug", help="named train config (debug)")
    p.add_argument("--data", required=True, help="dataset folder (data.generate output)")
    p.add_argument("--out", default=None, help="summary.json folder (default runs/train_<config>)")
    p.add_argument("--steps", type=int, default=None, help="override steps")
    p.add_argument("--warmup", type=int, default=None, help="override warmup steps")
    p.add_argument("--seed", type=int, default=None, help="override seed")
    p.add_argument("--level", default=None, help="override prompt level")
    p.add_argument("--ckpt-every", type=int, default=None, help="override steps between "
                   "checkpoints")
    p.add_argument("--fresh", action="store_true", help="delete <out>/ckpt.npz and start over")
    a = p.parse_args(argv)
    enable_compile_cache()  # $CRAYON_JAX_COMPILE_CACHE=off disables it

    from crayon_jax.train import checkpoint, loop
    from crayon_jax.train.config import get_config

    over = {k: v for k, v in (("steps", a.steps), ("warmup", a.warmup), ("seed", a.seed),
                              ("level", a.level), ("ckpt_every", a.ckpt_every))
            if v is not None}
    cfg = get_config(a.config, **over)
    out = Path(a.out or f"runs/train_{cfg.name}")
    if a.fresh:
        (out / checkpoint.CKPT_NAME).unlink(missing_ok=True)
    summary, _ = loop.run(cfg, a.data, ckpt_dir=out, log=lambda r: print(json.dumps(
        {k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()}), flush=True))
    write_atomic(out / "summary.json", json.dumps(summary, indent=1).encode())
    print(json.dumps({k: v for k, v in summary.items() if k != "history"}, indent=1))


if __name__ == "__main__":
    main()
