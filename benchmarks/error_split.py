"""Why a policy fails more on one split: answer errors against success at a given error.

Usage:
  python benchmarks/error_split.py SWEEP_DIR [SWEEP_DIR ...] [--policy SUBSTRING] \
      [--preset strict_clear] [--level d] [--out FILE.md]

For each (policy, level) row of the sweep folders' records (``crayon-jax eval`` output), and
each split and category, prints the trials, the success rate, median answer errors (contact in
mm, approach z / finger y / moving direction M in degrees), and the trials binned by the
worst of the three direction errors: the share of trials in each bin and the success rate in
it. Lower success on one split at the same error (a column of the bins) says the split is
harder to act on; equal success at each error but more trials in the high-error bins says
the policy's answers are worse there.

Rows whose policy contains ``--policy`` are kept (default all). Several folders are read as
one (rows of the same name are merged; give folders of different trial sets for different
trials). With ``--out`` the markdown is also written to a file.
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import numpy as np

from crayon_jax.eval import harness

BINS = (5.0, 10.0, 20.0, 45.0)  # worst direction error edges, degrees


def _bin_labels() -> list[str]:
    edges = (0.0,) + BINS
    return [f"{a:g}-{b:g}°" for a, b in zip(edges, BINS, strict=False)] + [f"> {BINS[-1]:g}°"]


def summarize(recs: list[dict], preset: str) -> dict:
    """Trials, success, median errors and the per-bin share and success of records.

    Args:
      recs: record dicts (``harness.load_records``) of one row and group of trials.
      preset: the success preset.

    Returns:
      dict: ``n``, ``success``, ``contact_mm``, ``z``, ``y``, ``m`` (medians over answered
      trials, NaN errors left out), ``bins``: per bin (share of trials, success rate or NaN).
    """
    s = np.concatenate([r[f"success_{preset}"] for r in recs]).astype(bool)
    errs = {k: np.concatenate([r[k] for r in recs]).astype(np.float64)
            for k in ("contact_err_mm", "z_err_deg", "y_err_deg", "m_err_deg")}
    # an unanswered trial (NaN errors) counts in the worst bin
    worst = np.nan_to_num(np.max([errs["z_err_deg"], errs["y_err_deg"], errs["m_err_deg"]],
                                 axis=0), nan=180.0)
    idx = np.digitize(worst, BINS, right=True)
    bins = []
    for b in range(len(BINS) + 1):
        sel = idx == b
        bins.append((float(sel.mean()) if len(s) else np.nan,
                     float(s[sel].mean()) if sel.any() else np.nan))

    def med(k):
        v = errs[k][np.isfinite(errs[k])]
        return float(np.median(v)) if len(v) else np.nan

    return dict(n=len(s), success=float(s.mean()) if len(s) else np.nan,
                contact_mm=med("contact_err_mm"), z=med("z_err_deg"), y=med("y_err_deg"),
                m=med("m_err_deg"), bins=bins)


def markdown(rows: dict[tuple[str, str], dict[str, list[dict]]], preset: str) -> str:
    """One table per (policy, level): a line per split, then per category."""
    out = []
    head = ("| split / category | n | success | contact mm | z° | y° | M° | "
            + " | ".join(f"{b}: share, success" for b in _bin_labels()) + " |")
    for (policy, level), groups in sorted(rows.items()):
        out += [f"**{policy}** at level ({level}), `{preset}`", "", head,
                "|" + "---|" * (7 + len(BINS) + 1)]
        # each split, then its categories
        for name in sorted(groups, key=lambda k: (k.split(" / ")[0], " / " in k, k)):
            recs = groups[name]
            t = summarize(recs, preset)
            cells = " | ".join("–" if np.isnan(sh) or sh == 0 else
                               f"{sh:.2f}, {su:.2f}" for sh, su in t["bins"])
            out.append(f"| {name} | {t['n']} | {t['success']:.3f} | {t['contact_mm']:.1f} | "
                       f"{t['z']:.1f} | {t['y']:.1f} | {t['m']:.1f} | {cells} |")
        out.append("")
    return "\n".join(out)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dirs", nargs="+", type=Path, help="sweep folders with records/")
    p.add_argument("--policy", default="", help="keep rows whose policy contains this")
    p.add_argument("--preset", default="strict_clear")
    p.add_argument("--level", default="", help="keep this prompt level only")
    p.add_argument("--out", type=Path, help="also write the markdown here")
    a = p.parse_args(argv)
    rows: dict = collections.defaultdict(lambda: collections.defaultdict(list))
    for d in a.dirs:
        recs = harness.load_records(d)
        if not recs:
            raise SystemExit(f"{d}: no records/*/*/group_*.npz; give a crayon-jax eval folder")
        for r in recs:
            pol, lv = str(r["policy"]), str(r["level"])
            if a.policy not in pol or (a.level and lv != a.level) or not int(r["n"]):
                continue
            if f"success_{a.preset}" not in r:
                raise SystemExit(f"{d}: records of {pol} have no preset {a.preset!r}")
            g = rows[(pol, lv)]
            for key in (str(r["split"]), f"{r['split']} / {r['category']}"):
                g[key].append(r)
    if not rows:
        raise SystemExit(f"no records match --policy {a.policy!r} --level {a.level!r}")
    text = markdown(rows, a.preset)
    print(text)
    if a.out:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
