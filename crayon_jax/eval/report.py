"""Sweep records -> the paper's Table 1 layout (rows = policies; seen / unseen categories)."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import numpy as np

from crayon_jax.constants import REASONS
from crayon_jax.eval.metrics import sign_test, wilson_interval

# The paper's Table 1 averages (its category columns are icons, not names, so only the AVG
# columns carry over): success rate over seen / unseen categories, finger and suction grippers.
PAPER_ROWS = {
    "paper: Ours(f)": (0.74, 0.72),
    "paper: Ours(s)": (0.80, 0.79),
    "paper: ManipLLM (s)": (0.51, 0.47),
}
SPLIT_OF_COLUMN = {"test_seen": "seen", "test_unseen": "unseen", "train": "train"}


def _cell(k: int, n: int) -> dict:
    lo, hi = wilson_interval(k, n)
    return dict(successes=k, n=n, rate=(k / n if n else float("nan")), ci95=[lo, hi])


def table_rows(records: list[dict], preset: str) -> list[dict]:
    """One row per (policy, level): per-category cells, pooled and category-mean per split.

    Pooled = trial-weighted over the split's trials (as the paper); ``mean`` = unweighted mean
    of the split's category rates. Cells carry successes, n, rate and the Wilson 95% interval.
    The reference preset drops trials that could not run (PROTOCOL.md §3) from ``n``.

    Args:
      records: ``harness.load_records`` output; preset: which preset's outcomes.
    """
    drop = ("unparsed", "off_object", "no_depth", "unstable", "not_settled")
    drop_ids = [REASONS.index(r) for r in drop]
    rows: dict[tuple[str, str], dict] = {}
    for r in records:
        key = (str(r["policy"]), str(r["level"]))
        if f"success_{preset}" not in r:
            continue
        row = rows.setdefault(key, dict(policy=key[0], level=key[1], preset=preset, cats={},
                                        reasons={}, backend=set()))
        succ = r[f"success_{preset}"].astype(bool)
        reason = r[f"reason_{preset}"]
        keep = ~np.isin(reason, drop_ids) if preset == "reference" else np.ones_like(succ)
        cat = (SPLIT_OF_COLUMN.get(str(r["split"]), str(r["split"])), str(r["category"]))
        k, n = row["cats"].get(cat, (0, 0))
        row["cats"][cat] = (k + int(succ[keep].sum()), n + int(keep.sum()))
        for c in reason:
            row["reasons"][REASONS[int(c)]] = row["reasons"].get(REASONS[int(c)], 0) + 1
        row["backend"].add(str(r["backend"]))
    out = []
    for (_, _), row in sorted(rows.items()):
        res = dict(policy=row["policy"], level=row["level"], preset=preset,
                   backend=",".join(sorted(row["backend"])), reasons=row["reasons"],
                   categories={f"{s}/{c}": _cell(*kn)
                               for (s, c), kn in sorted(row["cats"].items())})
        for s in ("seen", "unseen"):
            cells = [kn for (ss, _), kn in row["cats"].items() if ss == s]
            k, n = sum(c[0] for c in cells), sum(c[1] for c in cells)
            res[f"{s}_pooled"] = _cell(k, n)
            rates = [c[0] / c[1] for c in cells if c[1]]
            res[f"{s}_mean"] = float(np.mean(rates)) if rates else float("nan")
        out.append(res)
    return out


def _fmt(x: float) -> str:
    return "–" if x != x else f"{x:.2f}"


def markdown_table(rows: list[dict], paper: bool = True) -> str:
    """Table 1 layout in Markdown: seen categories, seen pooled/mean, unseen ones, unseen
    pooled/mean; cells are ``rate (n)``; pooled cells add the Wilson 95% interval."""
    cats = sorted({c for r in rows for c in r["categories"]})
    seen = [c for c in cats if c.startswith("seen/")]
    unseen = [c for c in cats if c.startswith("unseen/")]
    head = (["policy", "level"] + [c.split("/", 1)[1] for c in seen] + ["**seen pooled**",
            "seen mean"] + [c.split("/", 1)[1] for c in unseen] + ["**unseen pooled**",
                                                                   "unseen mean"])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cell = lambda c, r=r: (f"{_fmt(r['categories'][c]['rate'])} ({r['categories'][c]['n']})"
                               if c in r["categories"] else "")
        pooled = lambda s, r=r: (f"**{_fmt(r[s]['rate'])}** [{r[s]['ci95'][0]:.2f}, "
                                 f"{r[s]['ci95'][1]:.2f}] ({r[s]['n']})")
        vals = ([r["policy"], r["level"]] + [cell(c) for c in seen]
                + [pooled("seen_pooled"), _fmt(r["seen_mean"])] + [cell(c) for c in unseen]
                + [pooled("unseen_pooled"), _fmt(r["unseen_mean"])])
        lines.append("| " + " | ".join(vals) + " |")
    if paper:
        for name, (s, u) in PAPER_ROWS.items():
            vals = [name, "d"] + [""] * len(seen) + [f"{s:.2f}", ""] + [""] * len(unseen) + [
                f"{u:.2f}", ""]
            lines.append("| " + " | ".join(vals) + " |")
    return "\n".join(lines)


def reasons_table(rows: list[dict]) -> str:
    """Reason-code counts per row, Markdown."""
    names = [r for r in REASONS if any(r in row["reasons"] for row in rows)]
    lines = ["| policy | level | " + " | ".join(names) + " |", "|" + "---|" * (len(names) + 2)]
    for row in rows:
        lines.append(f"| {row['policy']} | {row['level']} | "
                     + " | ".join(str(row["reasons"].get(n, 0)) for n in names) + " |")
    return "\n".join(lines)


def text_table(rows: list[dict]) -> str:
    """A compact plain-text summary for the terminal."""
    lines = [f"{'policy':32s} {'lvl':3s} {'seen':>6s} {'n':>5s} {'unseen':>7s} {'n':>5s}"]
    for r in rows:
        s, u = r["seen_pooled"], r["unseen_pooled"]
        lines.append(f"{r['policy'][:32]:32s} {r['level']:3s} {_fmt(s['rate']):>6s} "
                     f"{s['n']:5d} {_fmt(u['rate']):>7s} {u['n']:5d}")
    return "\n".join(lines)


def write_csv(rows: list[dict], path: Path) -> None:
    """One line per (policy, level, column) with successes, n, rate and interval."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["policy", "level", "preset", "column", "successes", "n", "rate", "ci_low",
                "ci_high"])
    for r in rows:
        cols = dict(r["categories"], seen_pooled=r["seen_pooled"],
                    unseen_pooled=r["unseen_pooled"])
        for name, c in cols.items():
            w.writerow([r["policy"], r["level"], r["preset"], name, c["successes"], c["n"],
                        f"{c['rate']:.4f}", f"{c['ci95'][0]:.4f}", f"{c['ci95'][1]:.4f}"])
    Path(path).write_text(buf.getvalue())


def write_json(rows: list[dict], path: Path) -> None:
    """All rows as JSON."""
    Path(path).write_text(json.dumps(rows, indent=1) + "\n")


def plot_categories(rows: list[dict], path: Path, title: str = "") -> None:
    """Per-category bar plot (one bar group per category, one bar per policy row)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cats = sorted({c for r in rows for c in r["categories"]})
    fig, ax = plt.subplots(figsize=(max(6, 0.6 * len(cats) * max(1, len(rows)) / 2), 4))
    w = 0.8 / max(1, len(rows))
    for i, r in enumerate(rows):
        vals = [r["categories"].get(c, {}).get("rate", np.nan) for c in cats]
        ax.bar(np.arange(len(cats)) + i * w, vals, w, label=f"{r['policy']} ({r['level']})")
    ax.set_xticks(np.arange(len(cats)) + 0.4 - w / 2, [c.replace("/", "\n") for c in cats],
                  fontsize=7, rotation=60)
    ax.set_ylim(0, 1)
    ax.set_ylabel("success rate")
    ax.set_title(title)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_error_success(records: list[dict], preset: str, path: Path) -> None:
    """Success against approach-angle and contact error, one panel each (answered trials)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    by = {}
    for r in records:
        if f"success_{preset}" not in r or not len(r["z_err_deg"]):
            continue
        b = by.setdefault(str(r["policy"]), {"z": [], "c": [], "s": []})
        b["z"].append(r["z_err_deg"])
        b["c"].append(r["contact_err_mm"])
        b["s"].append(r[f"success_{preset}"])
    for name, b in by.items():
        z, c, s = (np.concatenate(b[k]) for k in ("z", "c", "s"))
        for ax, e, edges in ((axes[0], z, [0, 1, 2, 3, 5, 8, 12, 20, 45, 180]),
                             (axes[1], c, [0, 1, 2, 3, 5, 10, 20, 50, 1e4])):
            idx = np.digitize(np.nan_to_num(e, nan=1e9), edges[1:-1])
            rates = [s[idx == i].mean() if (idx == i).any() else np.nan
                     for i in range(len(edges) - 1)]
            ax.plot(range(len(rates)), rates, "o-", label=name)
            ax.set_xticks(range(len(rates)), [f"<{x:g}" for x in edges[1:]], fontsize=7)
    axes[0].set_xlabel("approach (z) error, deg")
    axes[1].set_xlabel("contact error, mm")
    for ax in axes:
        ax.set_ylim(0, 1)
        ax.set_ylabel(f"success ({preset})")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def draw_answer(image: np.ndarray, pred_px, pred_z_px, success: bool, label: str,
                crop: int = 224) -> np.ndarray:
    """A sample for the image grid: the prompted image, centre-cropped to ``crop`` px (the
    camera looks at the object's origin), with the answered contact (white ring) and the
    answered approach (white line toward the projection of P - 0.13 z, like the red crayon)
    drawn on it, a green (success) or red frame and a caption.

    Args:
      image: ``[H, W, 3]`` uint8 with the prompt drawn; pred_px: answered contact (row, col)
      or NaN; pred_z_px: end of the answered -z stroke (row, col) or NaN; success: outcome;
      label: caption; crop: output size.

    Returns:
      ``[crop, crop, 3]`` uint8.
    """
    import cv2

    h, w = image.shape[:2]
    r0, c0 = (h - crop) // 2, (w - crop) // 2
    img = np.ascontiguousarray(image[r0:r0 + crop, c0:c0 + crop].copy())
    if np.all(np.isfinite(pred_px)):
        c = (int(pred_px[1]) - c0, int(pred_px[0]) - r0)
        cv2.circle(img, c, 6, (255, 255, 255), 1)
        if np.all(np.isfinite(pred_z_px)):
            cv2.line(img, c, (int(pred_z_px[1]) - c0, int(pred_z_px[0]) - r0), (255, 255, 255),
                     1)
    colour = (0, 200, 0) if success else (220, 0, 0)
    cv2.rectangle(img, (0, 0), (crop - 1, crop - 1), colour, 4)
    for thick, col in ((3, (0, 0, 0)), (1, (255, 255, 255))):
        cv2.putText(img, label[:34], (6, crop - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, col, thick)
    return img


def save_grid(images: list[np.ndarray], path: Path, cols: int = 4) -> None:
    """Tiles equally sized RGB images into one PNG (rows of ``cols``)."""
    import cv2

    if not images:
        return
    tiles = list(images)
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[i:i + cols], 1) for i in range(0, len(tiles), cols)]
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(rows, 0), cv2.COLOR_RGB2BGR))


def auc(scores: np.ndarray, labels: np.ndarray) -> float:
    """Area under the ROC curve of ``scores`` for binary ``labels`` (Mann-Whitney, ties
    counted half); NaN without both classes."""
    s = np.asarray(scores, np.float64)
    y = np.asarray(labels, bool)
    pos, neg = s[y], s[~y]
    if not len(pos) or not len(neg):
        return float("nan")
    greater = (pos[:, None] > neg[None]).sum() + 0.5 * (pos[:, None] == neg[None]).sum()
    return float(greater / (len(pos) * len(neg)))


def auc_rows(rows: list[dict]) -> list[dict]:
    """AUC of the VLA's log-likelihood for simulated success, per category and pooled per
    split: ``[{"column", "n", "successes", "auc"}]``."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        groups.setdefault(f"{SPLIT_OF_COLUMN.get(r['split'], r['split'])}/{r['category']}",
                          []).append(r)
        groups.setdefault(f"{SPLIT_OF_COLUMN.get(r['split'], r['split'])} pooled", []).append(r)
    out = []
    for col, rs in sorted(groups.items()):
        y = np.array([r["success"] for r in rs])
        out.append(dict(column=col, n=len(rs), successes=int(y.sum()),
                        auc=auc(np.array([r["loglik"] for r in rs]), y)))
    return out


def paired_comparison(records_a: list[dict], records_b: list[dict], preset: str,
                      common: bool = False) -> list[dict]:
    """Two sweeps of one trial set compared trial by trial (MJX vs native, two machines).

    Records are matched by (policy, level, scene group); within a group the trials are the
    same (the trial set fixes them), so every number is paired. Per (policy, level) row present
    in both, per split and over ``both``:

    - ``a_rate`` / ``b_rate``: success rates; ``agree``: the fraction of trials with the same
      success; ``a_only`` / ``b_only``: trials succeeding in one sweep only (``b_rate - a_rate
      = (b_only - a_only) / trials``); ``sign_p``: the exact sign test of those two counts
      (``metrics.sign_test``), whether one sweep succeeds more often than chance allows;
    - ``same_px``: the same predicted contact pixel (none in both, NaN, counts as the same);
      ``same_dirs``: the same three lifted directions within 1e-5 (rotated from the answer by
      the camera only, so the same answer); ``differ_same_answer``: trials whose success
      differs although pixel and directions agree (the simulators' share of the
      disagreement);
    - ``pose_diff_p50`` / ``pose_diff_max``: the largest |pred_pose a - pred_pose b| entry per
      trial (m or unit), over trials where it is finite.

    Args:
      records_a, records_b: ``harness.load_records`` outputs (policy names already mapped
        onto each other where the same checkpoint was loaded from another path).
      preset: the scoring preset (``success_<preset>`` in the records).
      common: only the groups that every shared row finished in both (a sweep cut short), so
        all rows are over the same trials; otherwise each row over its own shared groups.

    Returns:
      one dict per (row, split) with the keys above plus ``policy``, ``level``, ``split``,
      ``groups``, ``trials``.

    Raises:
      ValueError: a group whose trials (count or views) differ between the two.
    """
    def by_row(recs):
        rows: dict = {}
        for r in recs:
            rows.setdefault((str(r["policy"]), str(r["level"])), {})[int(r["group"])] = r
        return rows

    ra, rb = by_row(records_a), by_row(records_b)
    key = f"success_{preset}"
    shared = sorted(set(ra) & set(rb))
    every = set.intersection(*(set(ra[r]) & set(rb[r]) for r in shared)) if shared else set()
    out = []
    for row in shared:
        groups = sorted(every if common else set(ra[row]) & set(rb[row]))
        per: dict = {}
        for g in groups:
            x, y = ra[row][g], rb[row][g]
            if int(x["n"]) != int(y["n"]) or not np.array_equal(x["view"], y["view"]):
                raise ValueError(f"group {g} of {row}: the trials differ between the two "
                                 "sweeps; compare sweeps of the same trial set")
            d = per.setdefault(str(x["split"]), dict(sa=[], sb=[], px=[], dirs=[], pose=[]))
            d["sa"].append(np.asarray(x[key], bool))
            d["sb"].append(np.asarray(y[key], bool))
            qa, qb = np.asarray(x["pred_px"]), np.asarray(y["pred_px"])  # NaN: nothing read
            d["px"].append(np.all((qa == qb) | (np.isnan(qa) & np.isnan(qb)), axis=-1))
            pa, pb = np.asarray(x["pred_pose"]), np.asarray(y["pred_pose"])  # [n, 4, 3]
            diff = np.abs(pa - pb)
            close = (diff <= 1e-5) | (np.isnan(pa) & np.isnan(pb))
            d["dirs"].append(close.all(axis=-1)[:, 1:].all(axis=-1))
            d["pose"].append(np.where(np.isnan(diff), -np.inf, diff)
                             .max(axis=(1, 2), initial=-np.inf))
        for split in (sorted(per) + ["both"]) if per else []:  # no shared group: no rows
            parts = list(per.values()) if split == "both" else [per[split]]
            sa, sb, px, dirs, pose = (np.concatenate([np.concatenate(p[k]) for p in parts])
                                      for k in ("sa", "sb", "px", "dirs", "pose"))
            if sa.size == 0:
                continue
            finite = pose[np.isfinite(pose)]
            a_only, b_only = int((sa & ~sb).sum()), int((sb & ~sa).sum())
            out.append(dict(
                policy=row[0], level=row[1], split=split, groups=len(groups), trials=int(sa.size),
                a_rate=float(sa.mean()), b_rate=float(sb.mean()), agree=float((sa == sb).mean()),
                a_only=a_only, b_only=b_only, sign_p=sign_test(a_only, b_only),
                same_px=float(px.mean()), same_dirs=float(dirs.mean()),
                differ_same_answer=int(((sa != sb) & px & dirs).sum()),
                pose_diff_p50=float(np.median(finite)) if finite.size else None,
                pose_diff_max=float(finite.max()) if finite.size else None))
    return out
