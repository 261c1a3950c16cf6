"""The paper's studies as data: which sweeps each needs and how its table reads (issue 18).

A study is a list of rows, each one (policy spec, prompt level, gripper) of a closed-loop sweep
with the paper's number beside it where the paper has one. ``plan`` turns a study and its
inputs into those rows; ``crayon-eval`` (``experiments.eval``) produces the records;
``study_table`` reads them back into rates with Wilson 95 % intervals, and ``compare`` says
for consecutive rows whether they differ (only where the intervals do not overlap) and whether
the paper's ordering is reproduced. ``experiments/studies.py`` is the command.

Studies (paper numbers: success rate seen / unseen, finger gripper unless stated):

- ``level``: one policy at prompt levels (a)-(d) (Table 3: Ex1 0.42/0.37, Ex2 0.55/0.50,
  Ex3 0.70/0.68, Ours 0.74/0.72) and, given, the model trained without the visual prompt
  (w/o v. 0.69/0.68) and the geometric reader at the same levels (no paper number).
- ``losses``: three models trained with L_T, L_T + L_O, L_T + L_O + L_P (appendix table:
  0.68/0.57, 0.71/0.70, 0.74/0.72).
- ``noise``: the policy and the geometric reader with the prompt's 2D directions turned by
  ``atan(P/100)``, P = 0-40 % (``noise-P:``; the paper's figure gives no numbers: "comparable
  to noise-free at 10 and 20 %, degradation at 30 and 40 %").
- ``gripper``: the policy's answers rolled out with the finger hand and with the suction cup
  (Table 1 averages: Ours(f) 0.74/0.72, Ours(s) 0.80/0.79); the oracle beside both.
- ``auto``: given (GT-drawn) vs automatic prompts for one model (0.74/0.72 vs 0.64/0.62).
"""

from __future__ import annotations

import dataclasses

from crayon_jax.eval import policies as pol
from crayon_jax.eval import report

STUDIES = ("level", "losses", "noise", "gripper", "auto")
NOISE_PERCENTS = (0, 10, 20, 30, 40)
GRIPPER_SUBDIR = "suction"  # suction sweeps live in <out>/suction (one gripper per folder)


@dataclasses.dataclass(frozen=True)
class Row:
    """One row of a study table.

    Attributes:
      label: what the row is (paper naming where there is one); spec: policy spec;
      level: prompt level of its records (``-`` for prompt-free policies); gripper:
      ``finger`` | ``suction``; paper: the paper's (seen, unseen) rates or None; x: the row's
      abscissa in a curve (noise %), None otherwise; series: curve name (rows of one series
      are ordered by ``x``).
    """

    label: str
    spec: str
    level: str
    gripper: str = "finger"
    paper: tuple[float, float] | None = None
    x: float | None = None
    series: str = ""


def _need(value: str | None, flag: str, study: str) -> str:
    if not value:
        raise ValueError(f"study {study!r} needs {flag}")
    return value


def plan(study: str, policy: str | None = None, no_prompt: str | None = None,
         losses: tuple[str | None, str | None, str | None] = (None, None, None),
         noise: tuple[int, ...] = NOISE_PERCENTS) -> list[Row]:
    """The rows of a study.

    Args:
      study: one of ``STUDIES``.
      policy: the prompt-reading policy under study (``vla:<dir>``, ``best-of-N:<dir>`` or
        ``geometric``); ``auto`` needs a model spec.
      no_prompt: checkpoint folder of the ``no_prompt`` model (level study, optional).
      losses: checkpoint folders of the ``lt``, ``lt_lo``, ``lt_lo_lp`` models.
      noise: noise percentages of the noise study.

    Raises:
      ValueError: unknown study (did-you-mean), or a missing / unsuitable input.
    """
    from crayon_jax.names import did_you_mean

    if study not in STUDIES:
        raise ValueError(f"unknown study {study!r}{did_you_mean(study, STUDIES)} known: "
                         f"{', '.join(STUDIES)}")
    if study == "losses":
        names = ("L_T", "L_T + L_O", "L_T + L_O + L_P")
        paper = ((0.68, 0.57), (0.71, 0.70), (0.74, 0.72))
        flags = ("--lt", "--lt-lo", "--lt-lo-lp")
        return [Row(n, f"vla:{_need(d, f, study)}", "d", paper=p)
                for n, d, f, p in zip(names, losses, flags, paper, strict=True)]
    spec = _need(policy, "--policy", study)
    if not pol.reads_drawn_prompt(spec):
        raise ValueError(f"--policy {spec}: a study needs a policy that reads the drawn prompt "
                         "(vla:<dir>, best-of-N:<dir> or geometric)")
    if study == "level":
        paper = {"a": (0.42, 0.37), "b": (0.55, 0.50), "c": (0.70, 0.68), "d": (0.74, 0.72)}
        names = {"a": "Ex1 (a)", "b": "Ex2 (b)", "c": "Ex3 (c)", "d": "Ours (d)"}
        rows = [Row(names[lv], spec, lv, paper=paper[lv], x=i, series=spec)
                for i, lv in enumerate("abcd")]
        if no_prompt:
            rows.append(Row("w/o v.", f"no-prompt:{no_prompt}", "d", paper=(0.69, 0.68)))
        if spec != "geometric":
            rows += [Row(f"geometric ({lv})", "geometric", lv, x=i, series="geometric")
                     for i, lv in enumerate("abcd")]
        return rows
    if study == "noise":
        specs = [spec] + (["geometric"] if spec != "geometric" else [])
        # P = 0 is the plain policy (noise-0 draws the same images and questions; tested), so
        # its rows reuse the policy's own records
        return [Row(f"{s} {p} %", f"noise-{p}:{s}" if p else s, "d", x=p, series=s)
                for s in specs for p in noise]
    if study == "gripper":
        return [Row("Ours(f)", spec, "d", "finger", paper=(0.74, 0.72)),
                Row("Ours(s)", spec, "d", "suction", paper=(0.80, 0.79)),
                Row("oracle, finger", "oracle", "-", "finger"),
                Row("oracle, suction", "oracle", "-", "suction")]
    ms = pol.model_spec(spec)
    if ms is None:
        raise ValueError(f"--policy {spec}: the auto study feeds a model (vla:<dir>)")
    return [Row("given prompts", spec, "d", paper=(0.74, 0.72)),
            Row("automatic prompts", f"auto:{ms[1]}", "-", paper=(0.64, 0.62))]


def sweeps(rows: list[Row]) -> dict[str, dict[str, set[str]]]:
    """What to evaluate: ``gripper -> {spec: levels}`` (one crayon-eval call per gripper)."""
    out: dict[str, dict[str, set[str]]] = {}
    for r in rows:
        out.setdefault(r.gripper, {}).setdefault(r.spec, set()).add(r.level)
    return out


def study_table(rows: list[Row], records: dict[str, list[dict]], preset: str) -> list[dict]:
    """Rates of every row from its gripper's records.

    Args:
      rows: ``plan`` output; records: gripper -> ``harness.load_records`` of its sweep
      folder; preset: scoring preset.

    Returns:
      one dict per row: the Row's fields plus ``seen`` / ``unseen`` cells (successes, n,
      rate, ci95) pooled over the split's trials.

    Raises:
      KeyError: a row without records (the sweep did not run it).
    """
    by_key = {}
    for grip, recs in records.items():
        for t in report.table_rows(recs, preset):
            by_key[(grip, t["policy"], t["level"])] = t
    out = []
    for r in rows:
        t = by_key.get((r.gripper, r.spec, r.level))
        if t is None:
            raise KeyError(f"no {preset} records for {r.spec} at level {r.level} "
                           f"({r.gripper}); run the study's sweep first")
        out.append(dict(dataclasses.asdict(r), seen=t["seen_pooled"], unseen=t["unseen_pooled"]))
    return out


def differs(a: dict, b: dict) -> bool:
    """True when two cells' Wilson 95 % intervals do not overlap (both have trials)."""
    if not a["n"] or not b["n"]:
        return False
    return a["ci95"][1] < b["ci95"][0] or b["ci95"][1] < a["ci95"][0]


def compare(table: list[dict]) -> list[dict]:
    """Consecutive rows that have paper numbers: our change and the paper's, per split.

    Returns:
      one dict per (row pair, split): ``a``, ``b`` labels, ``split``, ``ours`` (b - a),
      ``paper`` (b - a), ``significant`` (intervals apart) and ``verdict``: ``reproduced``
      (same sign as the paper, intervals apart), ``same sign, within CI``, ``equal, within
      CI``, ``opposite, within CI`` or ``reversed`` (opposite sign, intervals apart); ``no
      change`` when the paper's two numbers are equal, ``no trials`` when a cell is empty.
    """
    rows = [r for r in table if r["paper"] is not None]
    out = []
    for a, b in zip(rows, rows[1:], strict=False):
        for i, split in enumerate(("seen", "unseen")):
            ca, cb = a[split], b[split]
            ours = cb["rate"] - ca["rate"] if ca["n"] and cb["n"] else float("nan")
            paper = b["paper"][i] - a["paper"][i]
            sig = differs(ca, cb)
            if not ca["n"] or not cb["n"]:
                verdict = "no trials"
            elif paper == 0:
                verdict = "no change"
            elif ours == 0:
                verdict = "equal, within CI"
            elif ours * paper > 0:
                verdict = "reproduced" if sig else "same sign, within CI"
            else:
                verdict = "reversed" if sig else "opposite, within CI"
            out.append(dict(a=a["label"], b=b["label"], split=split, ours=ours, paper=paper,
                            significant=sig, verdict=verdict))
    return out


def markdown(table: list[dict], comparisons: list[dict]) -> str:
    """The study's table (rates, intervals, trial counts, paper numbers) and its comparisons."""
    cell = lambda c: (f"{c['rate']:.2f} [{c['ci95'][0]:.2f}, {c['ci95'][1]:.2f}] ({c['n']})"
                      if c["n"] else "– (0)")
    lines = ["| row | policy | level | gripper | seen | unseen | paper seen / unseen |",
             "|---|---|---|---|---|---|---|"]
    for r in table:
        paper = f"{r['paper'][0]:.2f} / {r['paper'][1]:.2f}" if r["paper"] else ""
        lines.append(f"| {r['label']} | `{r['spec']}` | {r['level']} | {r['gripper']} | "
                     f"{cell(r['seen'])} | {cell(r['unseen'])} | {paper} |")
    if comparisons:
        lines += ["", "| from | to | split | ours | paper | verdict |", "|---|---|---|---|---|---|"]
        lines += [f"| {c['a']} | {c['b']} | {c['split']} | {c['ours']:+.2f} | "
                  f"{c['paper']:+.2f} | {c['verdict']} |" for c in comparisons]
    return "\n".join(lines)


def plot_curves(table: list[dict], path, xlabel: str, title: str = "") -> None:
    """Success against ``x`` per series (seen solid, unseen dashed, Wilson bands)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for s in sorted({r["series"] for r in table if r["x"] is not None}):
        pts = sorted((r for r in table if r["series"] == s and r["x"] is not None),
                     key=lambda r: r["x"])
        x = [r["x"] for r in pts]
        for split, style in (("seen", "-o"), ("unseen", "--s")):
            y = [r[split]["rate"] for r in pts]
            line, = ax.plot(x, y, style, label=f"{s} {split}")
            ax.fill_between(x, [r[split]["ci95"][0] for r in pts],
                            [r[split]["ci95"][1] for r in pts], color=line.get_color(),
                            alpha=0.12)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("strict success")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
