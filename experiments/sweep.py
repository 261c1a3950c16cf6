"""Main job: a batched sweep of ground-truth and random policies on the procedural fixtures.

  crayon-jax bench                 # default: 256 trials per scene and policy, CPU
  crayon-jax bench --trials 4096 --batch 4096 --backend mjx   # on a GPU

(``python -m experiments.sweep`` and ``crayon-sweep`` are the same command.)

Prints a result table and writes ``<out>/results.json`` and ``<out>/success.png`` atomically.
Runtime of the default on a 2-core CPU (native backend): about a minute.
"""

from __future__ import annotations

import json
import time

from experiments import _cli
from experiments._env import enable_compile_cache, write_atomic


def _plot(rows, path) -> None:
    from experiments._plots import rate_bars

    rate_bars([f"{r['scene'].split('@')[0]}\n{r['policy']}" for r in rows],
              [r["rate"] for r in rows], [r["ci95"][0] for r in rows],
              [r["ci95"][1] for r in rows], path,
              f"{rows[0]['preset']} preset, {rows[0]['backend']} backend",
              colors=["tab:green" if r["policy"] == "gt" else "tab:gray" for r in rows])


def main(argv=None) -> None:
    p = _cli.Parser(description="Fixture sweep (GT and random policies).")
    from crayon_jax.sim import config

    p.add_argument("--trials", type=int, default=256, help="trials per scene and policy")
    p.add_argument("--batch", type=int, default=256, help="fixed batch size")
    _cli.add_choice(p, "--backend", ("auto", "mjx", "native"), "auto")
    _cli.add_choice(p, "--preset", sorted(config.PRESETS), "strict", what="scoring preset")
    p.add_argument("--seed", type=int, default=0, help="trial seed")
    p.add_argument("--out", default="runs/sweep", help="output folder")
    a = p.parse_args(argv)
    out = _cli.check_writable(a.out)
    enable_compile_cache()  # $CRAYON_JAX_COMPILE_CACHE=off disables it

    from crayon_jax.eval import sweep

    t0 = time.time()
    res = sweep.run_fixture_sweep(n_trials=a.trials, batch_size=a.batch, backend=a.backend,
                                  preset=a.preset, seed=a.seed)
    print(sweep.format_table(res.rows))
    payload = dict(args=vars(a), seconds=time.time() - t0, rows=res.rows)
    write_atomic(out / "results.json", json.dumps(payload, indent=1).encode())
    _plot(res.rows, out / "success.png")
    print(f"wrote {out / 'results.json'} and {out / 'success.png'} in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
