"""Two sweep folders of one trial set compared trial by trial (MJX vs native, two devices).

  python benchmarks/compare_sweeps.py A_DIR B_DIR --rename vla:runs/x=vla:.stage/ckpt \
      [--common] --out benchmarks/raw/compare.jsonl
  python benchmarks/compare_sweeps.py DIR DIR --rows vla:runs/lt vla:runs/lt_lo   # two rows

Both folders are ``crayon-jax eval`` (or ``experiments.studies``) output folders with
``records/``. ``--rename OLD=NEW`` maps a policy name of A onto B's where the same checkpoint
was loaded from another path (a substring replace, so ``noise-20:vla:runs/x`` becomes
``noise-20:vla:.stage/ckpt``). ``--rows P Q`` compares policy P of A with policy Q of B instead
(two policies of one study folder, on the same trials; each of its levels). ``--common`` keeps
only the scene groups every shared row finished in both folders. The numbers
(``report.paired_comparison``): success rates, the fraction of trials whose success agrees, the
trials succeeding in one folder only, the fraction with the same answer, the disagreements at
the same answer (the simulators' share), and the exact sign test of the one-folder-only counts
(``sign p``).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from crayon_jax.eval import harness, report


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--rename", action="append", default=[], help="OLD=NEW in A's policy names")
    p.add_argument("--rows", nargs=2, metavar=("P", "Q"),
                   help="compare policy P of A with policy Q of B (e.g. two rows of one study)")
    p.add_argument("--preset", default="strict_clear")
    p.add_argument("--common", action="store_true",
                   help="only the groups every shared row finished in both folders")
    p.add_argument("--out", type=Path, help="JSON lines of the rows (default: print only)")
    a = p.parse_args(argv)
    for d in (a.a, a.b):
        if not (d / "records").is_dir():
            p.error(f"{d}: no records/ folder; pass --out folders of crayon-jax eval sweeps")
    bad = [r for r in a.rename if "=" not in r]
    if bad:
        p.error(f"--rename {bad[0]}: give OLD=NEW")
    recs_a = harness.load_records(a.a)
    for old, new in (r.split("=", 1) for r in a.rename):
        for r in recs_a:
            r["policy"] = str(r["policy"]).replace(old, new)
    recs_b = harness.load_records(a.b)
    if a.rows:
        pair = f"{a.rows[0]} vs {a.rows[1]}"
        recs_a = [r | dict(policy=pair) for r in recs_a if str(r["policy"]) == a.rows[0]]
        recs_b = [r | dict(policy=pair) for r in recs_b if str(r["policy"]) == a.rows[1]]
        for d, pol, recs in ((a.a, a.rows[0], recs_a), (a.b, a.rows[1], recs_b)):
            if not recs:
                p.error(f"--rows: {d} has no records of policy {pol!r}")
    try:
        rows = report.paired_comparison(recs_a, recs_b, a.preset, a.common)
    except ValueError as e:
        p.error(str(e))
    if not rows:
        p.error(f"{a.a} and {a.b} share no (policy, level) row; map names with --rename")
    if a.out:
        a.out.write_text("".join(json.dumps(r) + "\n" for r in rows))
    print("| policy | level | split | trials | A | B | agree | A only | B only | same pixel | "
          "same directions | differ, same answer | pose diff p50 | sign p |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        p50 = "–" if r["pose_diff_p50"] is None else f"{r['pose_diff_p50']:.2g}"
        print(f"| {r['policy']} | {r['level']} | {r['split']} | {r['trials']} | "
              f"{r['a_rate']:.3f} | {r['b_rate']:.3f} | {r['agree']:.3f} | {r['a_only']} | "
              f"{r['b_only']} | {r['same_px']:.3f} | {r['same_dirs']:.3f} | "
              f"{r['differ_same_answer']} | {p50} | {r['sign_p']:.2g} |")


if __name__ == "__main__":
    main()
