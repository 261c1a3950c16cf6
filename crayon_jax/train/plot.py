"""Training curves: logged records -> one PNG (losses, learning rate, answer accuracy)."""

from __future__ import annotations

import json
from pathlib import Path


def read_metrics(path: str | Path) -> list[dict]:
    """The records of a ``metrics.jsonl`` (one JSON object a line)."""
    return [json.loads(line) for line in Path(path).read_text().splitlines() if line.strip()]


def plot_metrics(path: str | Path, png: str | Path) -> Path:
    """``plot_records`` of a ``metrics.jsonl`` written by ``loop.train``.

    Args:
      path: the ``metrics.jsonl``; png: output file.

    Returns:
      the PNG path.
    """
    return plot_records(read_metrics(path), png)


def plot_records(recs: list[dict], png: str | Path) -> Path:
    """Plots losses (log scale), the learning rate and answer accuracy against the step.

    Works for both trainers' records: ``loop.train``'s (``metrics.jsonl``: ``lr`` and, at
    validations, ``val_*`` / ``trainacc_*`` accuracy: contact within 5 px, each direction
    within 15 deg, all four) and ``loop.run``'s (``summary["history"]``: no learning rate, the
    teacher-forced ``exact`` rate of each step's batch as its accuracy).

    Args:
      recs: logged records, each with ``step`` and loss terms; png: output file.

    Returns:
      the PNG path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(16, 4.5))
    steps = [r["step"] for r in recs]
    for k in ("total", "text", "proj", "ortho"):
        if recs and k in recs[0]:
            ax[0].plot(steps, [r[k] for r in recs], label=k)
    ax[0].set_yscale("log")
    ax[0].set_title("training losses (batch means)")
    with_lr = [r for r in recs if "lr" in r]
    ax[1].plot([r["step"] for r in with_lr], [r["lr"] for r in with_lr])
    ax[1].set_title("learning rate" if with_lr else "learning rate (not logged)")
    val = [r for r in recs if "val_all_acc" in r]
    for k in ("contact", "up", "forward", "move", "all"):
        if not val:
            break
        line, = ax[2].plot([r["step"] for r in val], [r[f"val_{k}_acc"] for r in val],
                           marker="o", label=f"val {k}")
        ax[2].plot([r["step"] for r in val], [r[f"trainacc_{k}_acc"] for r in val], ":",
                   color=line.get_color())
    if val:
        ax[2].set_title("answer accuracy (solid: val objects, dotted: train samples)")
    else:  # loop.run: exact answers under teacher forcing, on the batch of that step
        exact = [r for r in recs if "exact" in r]
        ax[2].plot([r["step"] for r in exact], [r["exact"] for r in exact], label="exact")
        ax[2].set_title("exact answers (teacher forcing, training batch)")
    ax[2].set_ylim(0, 1)
    for a in ax:
        a.set_xlabel("step")
    for a in (ax[0], ax[2]):
        if a.get_legend_handles_labels()[0]:
            a.legend(fontsize=7)
    fig.tight_layout()
    Path(png).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=80)
    plt.close(fig)
    return Path(png)
