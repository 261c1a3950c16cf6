"""Tables of a sweep folder rebuilt from its per-trial records, also of a sweep cut short.

  crayon-jax eval-report runs/eval --preset strict_clear

A sweep stopped before it finished (the device's time limit, a kill) keeps the records of the
scene groups it finished (``crayon-jax eval`` resumes from them). This reads them without the
policies or the simulator, keeps only the groups that every (policy, level) row finished
(``harness.complete_records``), so that every row is over the same trials, and writes
``table_<preset>_report.md``, ``reasons_*``, ``rows_*.json/csv`` and the plots beside the records,
with the trial and group counts in the table's first line. ``--note`` adds a line (device,
code version) to that header. Where the folder has ``timings.jsonl`` (every call and shard of
``crayon-jax eval`` appends to it), ``report.json`` gets the end-to-end rate over all of them
(``harness.timing_summary``).
"""

from __future__ import annotations

import json
from pathlib import Path

from experiments import _cli
from experiments._env import write_atomic


def main(argv=None) -> dict:
    p = _cli.Parser(description="Table 1 of a sweep folder from its records (complete groups)")
    p.add_argument("out", help="a sweep folder of crayon-jax eval (with records/)")
    p.add_argument("--preset", default="strict_clear", help="comma list of presets")
    p.add_argument("--note", default="", help="a line added to the tables' header")
    a = p.parse_args(argv)
    out = Path(a.out)
    if not (out / "records").is_dir():
        p.error(f"{out}: no records/ folder; pass the --out folder of a crayon-jax eval sweep")
    _cli.check_writable(out, flag="out")
    from crayon_jax.eval import harness
    from experiments.eval import write_tables

    recs = harness.load_records(out)
    presets = tuple(s for s in a.preset.split(",") if s)
    missing = [ps for ps in presets if not any(f"success_{ps}" in r for r in recs)]
    if missing:
        p.error(f"--preset {','.join(missing)}: the records of {out} hold no such preset")
    kept, dropped = harness.complete_records(recs)
    groups = sorted({int(r["group"]) for r in kept})
    rows = sorted({(str(r["policy"]), str(r["level"])) for r in kept})
    n = sum(int(r["n"]) for r in kept) // max(len(rows), 1)
    head = (f"{n} trials per (policy, level) in the {len(groups)} scene groups that all "
            f"{len(rows)} rows finished ({len(dropped)} groups dropped: not finished by every "
            f"row); records of {out}." + (f" {a.note}" if a.note else ""))
    write_tables(kept, out, presets, lambda ps: f"Preset `{ps}`. {head}", suffix="_report")
    timing = harness.timing_summary(harness.read_timings(out))
    info = dict(trials_per_row=n, groups=groups, dropped_groups=dropped,
                rows=[list(r) for r in rows], note=a.note, timing=timing)
    write_atomic(out / "report.json", json.dumps(info, indent=1).encode())
    if timing["groups"]:
        print(f"\ntimings ({harness.TIMINGS}): {timing['outcomes']} trial outcomes in "
              f"{timing['groups']} groups by {timing['processes']} process(es), "
              f"{timing['wall_s']:.0f} s active wall = {timing['trials_per_s']:.1f} trials/s "
              f"(start-up {timing['startup_s']:.0f} s summed; after each process's first "
              f"group: {timing['warm_outcomes']} in {timing['warm_wall_s']:.0f} s = "
              f"{timing['warm_trials_per_s'] or 0:.1f} trials/s; render {timing['render_s']:.0f}, "
              f"policy {timing['policy_s']:.0f}, sim {timing['sim_s']:.0f}, waiting for "
              f"compiles {timing['wait_s']:.0f} s summed over groups)")
        if timing["cpu_self_s"] or timing["cpu_children_s"]:
            cpu = timing["cpu_self_s"] + timing["cpu_children_s"]
            print(f"CPU, start line to last line: {cpu:.0f} core-s = "
                  f"{1e3 * cpu / max(timing['outcomes'], 1):.1f} core-ms an outcome (the "
                  f"processes' own {timing['cpu_self_s']:.0f}, of which render "
                  f"{timing['cpu_render_s']:.0f}, policy {timing['cpu_policy_s']:.0f}, sim "
                  f"{timing['cpu_sim_s']:.0f}; their child processes, e.g. geometric's "
                  f"readers, {timing['cpu_children_s']:.0f})")
    print(f"\n{head}\nwrote {out}/table_*_report.md and report.json")
    return info


if __name__ == "__main__":
    main()
