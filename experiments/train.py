"""Train a named config on a dataset folder; checkpoint, resume, write a summary JSON.

  crayon-jax gen-data --config debug64 --out runs/data_debug64   # >= 64 samples
  crayon-jax train --config debug --data runs/data_debug64 --out runs/train_debug
  crayon-jax gen-data --config cpu --assets mjcf_assets --out runs/data_cpu
  crayon-jax train --config cpu --data runs/data_cpu --out runs/train_cpu
  crayon-jax train --config paper_small --data runs/data_cpu --out /tmp/ps \
      --set steps=2 warmup=1 batch_size=2 val_samples=2 max_minutes=0  # smoke

(``python -m experiments.train`` is the same command.)

The summary is printed and written to ``<out>/summary.json``. The state is saved to
``<out>/ckpt.npz`` every ``ckpt_every`` steps (``--ckpt-every``) and at the end; the same
command run again goes on from the last checkpoint (``--fresh`` deletes it first).

``stream`` configs (``cpu``) run ``loop.train``: the whole train split streamed from its
shards, validation accuracy on held-out train-split objects, ``<out>/metrics.jsonl``,
``<out>/best/ckpt.npz``; Ctrl-C saves a checkpoint first. Others run ``loop.run``
(``n_samples`` in memory, exact answers on them). Both plot their logged records to
``<out>/curves.png`` (``train.plot``).
"""

from __future__ import annotations

import json
import shutil
import signal
from pathlib import Path

from experiments import _cli
from experiments._env import enable_compile_cache, write_atomic


def main(argv=None) -> None:
    p = _cli.Parser(description=__doc__.split("\n\n")[0])
    from crayon_jax.train import config as tc

    _cli.add_config(p, tc.CONFIGS, "debug", "train config")
    p.add_argument("--data", required=True, help="dataset folder (crayon-jax gen-data output)")
    p.add_argument("--out", default=None, help="run folder (default runs/train_<config>)")
    p.add_argument("--steps", type=int, default=None, help="override steps")
    p.add_argument("--warmup", type=int, default=None, help="override warmup steps")
    p.add_argument("--seed", type=int, default=None, help="override seed")
    from crayon_jax.constants import LEVELS

    _cli.add_choice(p, "--level", (*LEVELS, "mixed"), help="override the prompt level",
                    what="prompt level")
    p.add_argument("--ckpt-every", type=int, default=None, help="override steps between "
                   "checkpoints")
    p.add_argument("--val-every", type=int, default=None, help="override steps between "
                   "validations (stream configs)")
    p.add_argument("--max-minutes", type=float, default=None, help="override the wall-time "
                   "cap (stream configs; 0 = none)")
    p.add_argument("--init-from", default=None, help="override: checkpoint folder to start "
                   "from (stage 2)")
    p.add_argument("--batch-size", type=int, default=None, help="override samples per step")
    _cli.add_set(p, "TrainConfig", "steps=10 lr=2e-3")
    p.add_argument("--fresh", action="store_true", help="delete <out>'s checkpoints and "
                   "metrics and start over")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--coordinator", default=None,
                   help="HOST:PORT of process 0: train as one of --num-processes processes "
                        "(one per host, jax.distributed), the mesh spanning all their devices; "
                        "every process runs the same command with its --process-id and reads "
                        "the same --data; process 0 writes --out, which must be a folder all "
                        "hosts share (a resume checks that every process sees its step)")
    p.add_argument("--num-processes", type=int, default=1, help="with --coordinator")
    p.add_argument("--process-id", type=int, default=0, help="with --coordinator: 0..N-1")
    a = p.parse_args(argv)
    if a.coordinator and not 0 <= a.process_id < a.num_processes:
        p.error(f"--process-id {a.process_id} is not in 0..{a.num_processes - 1} "
                f"(--num-processes {a.num_processes})")
    over = _cli.overrides(tc.TrainConfig, a.set, "train config", steps=a.steps,
                          warmup=a.warmup, seed=a.seed, level=a.level,
                          ckpt_every=a.ckpt_every, val_every=a.val_every,
                          max_minutes=a.max_minutes, init_from=a.init_from,
                          batch_size=a.batch_size)
    with _cli.user_errors("--config/--set"):
        cfg = tc.get_config(a.config, **over)
    out = _cli.check_writable(a.out or f"runs/train_{cfg.name}")
    _check_data(a.data, cfg)
    # Ctrl-C, and SIGTERM / SIGINT sent to a background run (where the shell starts it with
    # SIGINT ignored), raise KeyboardInterrupt: loop.train saves a checkpoint and returns.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    enable_compile_cache()  # $CRAYON_JAX_COMPILE_CACHE=off disables it
    writer = True
    if a.coordinator:
        if not cfg.stream:
            _cli.fail(f"--coordinator: train config {cfg.name!r} trains in memory; only "
                      "streaming configs (cpu, paper_*) run across processes")
        from crayon_jax.train.step import init_distributed

        writer = init_distributed(a.coordinator, a.num_processes, a.process_id)

    from crayon_jax.train import checkpoint, loop

    if a.fresh and writer:
        (out / checkpoint.CKPT_NAME).unlink(missing_ok=True)
        (out / loop.METRICS_NAME).unlink(missing_ok=True)
        shutil.rmtree(out / loop.BEST_DIR, ignore_errors=True)
    if a.coordinator:  # nobody reads --out before process 0 has cleared it
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices("train --fresh")
    show = _progress_log(cfg.steps, f"train {cfg.name}", enabled=not a.no_progress)
    from crayon_jax.train.plot import plot_metrics, plot_records
    from crayon_jax.train.step import ProcessMismatchError

    if cfg.stream:
        with _cli.user_errors("--out", checkpoint.CheckpointError, ProcessMismatchError):
            summary, _ = loop.train(cfg, a.data, out, log=show)
        if not writer:
            show.close()
            return
        plot_metrics(out / loop.METRICS_NAME, out / "curves.png")
    else:  # its records are the summary's history (restored with the checkpoint on resume)
        with _cli.user_errors("--out", checkpoint.CheckpointError):
            summary, _ = loop.run(cfg, a.data, ckpt_dir=out, log=show)
        lr = loop.schedule(cfg)  # loop.run does not log it; the schedule is a pure function
        plot_records([{**r, "lr": float(lr(r["step"]))} for r in summary["history"]],
                     out / "curves.png")
    show.close()
    write_atomic(out / "summary.json", json.dumps(summary, indent=1).encode())
    print(json.dumps({k: v for k, v in summary.items() if k != "history"}, indent=1))


def _progress_log(total: int, desc: str, enabled: bool = True):
    """The loop's ``log`` callback: each record printed as one JSON line, under a progress
    bar over the steps (on stderr) when ``enabled``; ``.close()`` ends the bar."""
    bar = None
    if enabled:
        from tqdm import tqdm

        bar = tqdm(total=total, desc=desc, unit="step", dynamic_ncols=True)

    def log(rec: dict) -> None:
        line = json.dumps({k: round(v, 4) if isinstance(v, float) else v
                           for k, v in rec.items()})
        if bar is None:
            print(line, flush=True)
            return
        if isinstance(rec.get("step"), int) and rec["step"] > bar.n:
            bar.update(rec["step"] - bar.n)
        bar.write(line)

    log.close = bar.close if bar is not None else (lambda: None)
    return log


def _check_data(data: str, cfg) -> None:
    """Fails (exit 2) unless ``data`` is a dataset folder holding what ``cfg`` reads."""
    _cli.check_dir(data, "--data", "make one with crayon-jax gen-data --config debug64 "
                   f"--out {data}")
    path = Path(data) / "summary.json"
    summary = json.loads(path.read_text()) if path.is_file() else {}
    if cfg.stream and summary.get("config") in ("debug", "debug64"):
        _cli.fail(f"--data {data} was made from the fixtures (data config "
                  f"{summary['config']!r}); train config {cfg.name!r} streams PartNet train "
                  "objects and validates on held-out ones: make its data with crayon-jax "
                  "gen-data --config cpu, or train --config debug on this folder")
    if not cfg.stream and cfg.n_samples and summary:
        have = summary.get("samples", 0)
        if have < cfg.n_samples:
            more = "--config debug64" if cfg.name == "debug" else "a larger data config"
            _cli.fail(f"--data {data} has {have} samples; train config {cfg.name!r} reads "
                      f"n_samples={cfg.n_samples}: make more with crayon-jax gen-data {more} "
                      f"--out DIR, or pass --set n_samples={have}")


if __name__ == "__main__":
    main()
