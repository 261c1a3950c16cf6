"""Main job: a batched sweep of ground-truth and random policies on the procedural fixtures.

  python -m experiments.sweep                 # default: 256 trials per scene and policy, CPU
  python -m experiments.sweep --trials 4096 --batch 4096 --backend mjx   # on a GPU

Prints a result table and writes ``<out>/results.json`` and ``<out>/success.png`` atomically.
Runtime of the default on a 2-core CPU (native backend): about a minute.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import tempfile
import time

from experiments._env import enable_compile_cache, write_atomic


def _plot(rows, path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [f"{r['scene'].split('@')[0]}\n{r['policy']}" for r in rows]
    rate = [r["rate"] for r in rows]
    err = [[r["rate"] - r["ci95"][0] for r in rows], [r["ci95"][1] - r["rate"] for r in rows]]
    fig, ax = plt.subplots(figsize=(1.4 * len(rows) + 2, 3.2))
    ax.bar(range(len(rows)), rate, yerr=err, capsize=4,
           color=["tab:green" if r["policy"] == "gt" else "tab:gray" for r in rows])
    ax.set_xticks(range(len(rows)), labels, fontsize=7)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("success (95% Wilson CI)")
    ax.set_title(f"{rows[0]['preset']} preset, {rows[0]['backend']} backend")
    fig.tight_layout()
    with tempfile.NamedTemporaryFile(dir=path.parent, suffix=".png", delete=False) as f:
        fig.savefig(f.name, dpi=110)
    os.replace(f.name, path)
    plt.close(fig)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="Fixture sweep (GT and random policies).")
    p.add_argument("--trials", type=int, default=256, help="trials per scene and policy")
    p.add_argument("--batch", type=int, default=256, help="fixed batch size")
    p.add_argument("--backend", default="auto", help="auto | mjx | native")
    p.add_argument("--preset", default="strict", help="strict | reference | collection")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/sweep", help="output folder")
    a = p.parse_args(argv)
    enable_compile_cache()  # $CRAYON_JAX_COMPILE_CACHE=off disables it

    from crayon_jax.eval import sweep

    t0 = time.time()
    res = sweep.run_fixture_sweep(n_trials=a.trials, batch_size=a.batch, backend=a.backend,
                                  preset=a.preset, seed=a.seed)
    print(sweep.format_table(res.rows))
    out = pathlib.Path(a.out)
    payload = dict(args=vars(a), seconds=time.time() - t0, rows=res.rows)
    write_atomic(out / "results.json", json.dumps(payload, indent=1).encode())
    _plot(res.rows, out / "success.png")
    print(f"wrote {out / 'results.json'} and {out / 'success.png'} in {time.time() - t0:.0f} s")


if __name__ == "__main__":
    main()
