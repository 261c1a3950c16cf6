"""Figure of MJX vs native agreement from a ``bench_partnet.py`` JSON (per-object rows).

  python benchmarks/plot_agreement.py benchmarks/raw/bench_partnet_cpu_2026-12-13.json out.png

Left: strict success rate per object on each engine, with the fraction of trials whose success
agrees. Right: |dq_MJX - dq_native| (median, p95, max) per object, log scale.
"""

from __future__ import annotations

import json
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def main(src: str, dst: str) -> None:
    res = json.load(open(src))
    rows = res["rows"]
    names = [f"{r['object']}\n{r['category']}" for r in rows]
    x = np.arange(len(rows))
    fig, (a, b) = plt.subplots(1, 2, figsize=(12, 4))
    a.bar(x - 0.2, [r["native_success"] for r in rows], 0.4, label="native MuJoCo")
    a.bar(x + 0.2, [r["mjx_success"] for r in rows], 0.4, label="MJX")
    for i, r in enumerate(rows):
        a.text(i, 1.02, f"{r['success_agree']:.2f}", ha="center", fontsize=8)
    a.set_xticks(x, names, fontsize=7)
    a.set_ylim(0, 1.12)
    a.set_ylabel("strict success rate (numbers: success agreement)")
    a.legend(fontsize=8, loc="center right")
    eps = 1e-5
    for key, mk in (("dq_abs_diff_p50", "o"), ("dq_abs_diff_p95", "s"), ("dq_abs_diff_max", "^")):
        b.semilogy(x, [max(r[key], eps) for r in rows], mk, label=key.replace("dq_abs_diff_", ""))
    b.axhline(0.01, color="grey", lw=0.8, ls="--")
    b.set_xticks(x, names, fontsize=7)
    b.set_ylabel("|dq MJX - dq native| (rad or m)")
    b.legend(fontsize=8)
    fig.suptitle(f"MJX vs native, same trials ({res['device']}, {res['date']}, "
                 f"{rows[0]['native_n']} trials per object)", fontsize=10)
    fig.tight_layout()
    fig.savefig(dst, dpi=110)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
