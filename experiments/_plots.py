"""Bar plots of success rates with their 95 % Wilson intervals, for the commands' reports."""

from __future__ import annotations


def rate_bars(labels, rates, lows, highs, path, title: str, ylabel: str = "success (95% "
              "Wilson CI)", colors=None) -> None:
    """Writes a bar per label (``rates`` with error bars to ``lows`` / ``highs``) to ``path``
    as a PNG, atomically and with the user's default mode."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from crayon_jax import fileio

    rates = list(rates)
    err = [[r - lo for r, lo in zip(rates, lows, strict=True)],
           [hi - r for r, hi in zip(rates, highs, strict=True)]]
    fig, ax = plt.subplots(figsize=(0.7 * len(rates) + 2.5, 3.4))
    ax.bar(range(len(rates)), rates, yerr=err, capsize=4, color=colors or "tab:green")
    ax.set_xticks(range(len(rates)), labels, fontsize=7, rotation=45 if len(rates) > 8 else 0,
                  ha="right" if len(rates) > 8 else "center")
    ax.set_ylim(0, 1.05)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    fig.tight_layout()
    with fileio.atomic_open(path) as f:  # the user's default mode (a temp file's is 0600)
        fig.savefig(f, dpi=110, format="png")
    plt.close(fig)


def write_gif(strip, path, frame_width: int, fps: float = 8.0) -> None:
    """Writes a frame strip (``[H, n * frame_width, 3]`` uint8, left to right in time) to
    ``path`` as a looping GIF, atomically and with the user's default mode."""
    import numpy as np
    from PIL import Image

    from crayon_jax import fileio

    frames = [Image.fromarray(f) for f in np.split(strip, strip.shape[1] // frame_width, 1)]
    with fileio.atomic_open(path) as f:
        frames[0].save(f, format="GIF", save_all=True, append_images=frames[1:],
                       duration=int(1000 / fps), loop=0)
