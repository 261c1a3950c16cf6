"""Training curves: ``metrics.jsonl`` -> one PNG (losses, learning rate, answer accuracy)."""

from __future__ import annotations

import json
from pathlib import Path


def read_metrics(path: str | Path) -> list[dict]:
    """The records of a ``metrics.jsonl`` (one JSON object a line)."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def plot_metrics(path: str | Path, png: str | Path) -> Path:
    """Plots losses (log scale), the learning rate and validation / training accuracy
    (contact within 5 px, each direction within 15 deg, all four) against the step.

    Args:
      path: ``metrics.jsonl`` written by ``loop.train``; png: output file.

    Returns:
      the PNG path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    recs = read_metrics(path)
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.5))
    steps = [r["step"] for r in recs]
    for k in ("total", "text", "proj", "ortho"):
        if recs and k in recs[0]:
            ax[0].plot(steps, [r[k] for r in recs], label=k)
    ax[0].set_yscale("log")
    ax[0].set_title("training losses (batch means)")
    ax[1].plot(steps, [r.get("lr", 0.0) for r in recs])
    ax[1].set_title("learning rate")
    val = [r for r in recs if "val_all_acc" in r]
    for k, style in (("contact", "-"), ("up", "-"), ("forward", "-"), ("move", "-"),
                     ("all", "-")):
        line, = ax[2].plot([r["step"] for r in val], [r[f"val_{k}_acc"] for r in val],
                           style, marker="o", label=f"val {k}")
        ax[2].plot([r["step"] for r in val], [r[f"trainacc_{k}_acc"] for r in val], ":",
                   color=line.get_color())
    ax[2].set_ylim(0, 1)
    ax[2].set_title("answer accuracy (solid: val objects, dotted: train samples)")
    for a in ax:
        a.set_xlabel("step")
    for a in (ax[0], ax[2]):
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png, dpi=80)
    plt.close(fig)
    return Path(png)
