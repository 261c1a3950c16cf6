"""The paper's studies, one command each (``crayon_jax.eval.studies``; issue 18).

    python -m experiments.studies STUDY --policy vla:runs/train_cpu_mixed [inputs] \
        --trialset large --trialset-dir .trialset_large --out runs/eval_large_cpu

STUDY is ``level`` | ``losses`` | ``noise`` | ``gripper`` | ``auto``. The command runs
``crayon-eval`` for the rows the study needs into ``--out`` (suction rows into
``<out>/suction``), so rows already swept there are reused and a killed study resumes; then it
writes ``study_<STUDY>.md`` / ``.json`` (rates with Wilson 95 % intervals and trial counts, the
paper's numbers, and for consecutive rows whether they differ and whether the paper's ordering
is reproduced) and, for ``level`` and ``noise``, ``study_<STUDY>.png``.

On one host with several processes (the GPU plan), ``--shard I/N`` runs only the scene groups
with index % N == I (as ``crayon-eval --shard``) and writes no table; when all shards are done,
``--report-only`` writes the table from the folder's records without sweeping.
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
from pathlib import Path

from experiments import _cli
from experiments._env import write_atomic

ROOT = Path(__file__).resolve().parents[1]


_fail = _cli.fail


def parse_args(argv=None) -> argparse.Namespace:
    p = _cli.Parser(
        prog="crayon-studies", description="The paper's studies (prompt levels, losses, noise, "
        "gripper, automatic prompts) as closed-loop sweeps.")
    from crayon_jax.eval import studies, trialset
    from crayon_jax.sim import config as sim_config

    p.add_argument("study", type=_cli.choice(studies.STUDIES, "study"),
                   metavar="{" + ",".join(studies.STUDIES) + "}", help="the study to run")
    p.add_argument("--policy", default="", help="the prompt-reading policy under study: "
                   "vla:<dir> | best-of-N:<dir> | geometric")
    p.add_argument("--no-prompt", default="", help="level study: checkpoint folder of the "
                   "no_prompt model (the paper's w/o v. row)")
    p.add_argument("--lt", default="", help="losses study: the lt model's folder")
    p.add_argument("--lt-lo", default="", help="losses study: the lt_lo model's folder")
    p.add_argument("--lt-lo-lp", default="", help="losses study: the lt_lo_lp model's folder")
    p.add_argument("--noise", default=",".join(map(str, studies.NOISE_PERCENTS)),
                   help="noise study: comma list of percentages")
    _cli.add_config(p, trialset.CONFIGS, "shared", "trial-set config", flag="--trialset")
    p.add_argument("--trialset-dir", default=None, help="trial-set folder")
    p.add_argument("--split", default="seen,unseen")
    p.add_argument("--assets", default="mjcf_assets")
    _cli.add_choice(p, "--preset", sorted(sim_config.PRESETS), "strict_clear",
                    help="scoring preset of the tables", what="scoring preset")
    _cli.add_choice(p, "--backend", ("auto", "mjx", "native"), "auto")
    p.add_argument("--batch", type=int, default=64, help="rollout batch (as crayon-jax eval)")
    p.add_argument("--policy-batch", type=int, default=64, help="VLA rows per policy call")
    p.add_argument("--extract-workers", type=int, default=0,
                   help="processes geometric reads the drawn prompts in")
    p.add_argument("--unseen-first", action="store_true",
                   help="the unseen groups first (a study cut short has both columns)")
    p.add_argument("--compile-workers", type=int, default=-1)
    p.add_argument("--trialset-workers", type=int, default=1)
    p.add_argument("--auto-scorer", default="runs/auto_scorer.npz")
    p.add_argument("--only-ids", default="")
    p.add_argument("--out", default="runs/studies", help="sweep folder (shared by studies)")
    p.add_argument("--shard", default="0/1", help="I/N: sweep only the scene groups with "
                   "index %% N == I, and write no table (several processes on one host)")
    p.add_argument("--report-only", action="store_true",
                   help="write the table from the records in --out, without sweeping")
    p.add_argument("--no-progress", action="store_true")
    return p.parse_args(argv)


def _eval_argv(a, specs: dict[str, set[str]], out: Path, gripper: str) -> list[str]:
    pols, levels = [], set()
    for spec, lvs in specs.items():
        real = sorted(lv for lv in lvs if lv != "-")
        levels.update(real)
        pols.append(f"{spec}@{''.join(real)}" if real else spec)
    argv = ["--policy", ",".join(pols), "--level", ",".join(sorted(levels) or ["d"]),
            "--trialset", a.trialset, "--split", a.split, "--assets", a.assets,
            "--preset", a.preset, "--backend", a.backend, "--batch", str(a.batch),
            "--policy-batch", str(a.policy_batch), "--extract-workers", str(a.extract_workers),
            "--compile-workers", str(a.compile_workers), "--trialset-workers",
            str(a.trialset_workers), "--auto-scorer", a.auto_scorer, "--gripper", gripper,
            "--shard", a.shard, "--out", str(out), "--no-media"]
    if a.trialset_dir:
        argv += ["--trialset-dir", a.trialset_dir]
    if a.only_ids:
        argv += ["--only-ids", a.only_ids]
    if a.no_progress:
        argv.append("--no-progress")
    if a.unseen_first:
        argv.append("--unseen-first")
    return argv


def _run_info(out: Path) -> dict:
    """Device and backend of a study folder's sweeps: its ``summary.json`` (written when a
    crayon-eval call finishes), else the latest process start in ``timings.jsonl`` (a call cut
    by a timeout), else ``{}`` (the table then says ``?``)."""
    from crayon_jax.eval import harness

    if (out / "summary.json").is_file():
        return json.loads((out / "summary.json").read_text())
    starts = [ln for ln in harness.read_timings(out)
              if ln.get("event") == "start" and "device" in ln]
    return max(starts, key=lambda ln: ln["t"]) if starts else {}


def main(argv=None) -> None:
    a = parse_args(argv)
    code = _cli.git_hash(ROOT)  # the code this run imports, read before its sweeps
    from crayon_jax.eval import harness, studies
    from experiments import eval as crayon_eval

    try:
        noise = tuple(int(x) for x in a.noise.split(",") if x.strip())
    except ValueError:
        _fail(f"--noise {a.noise!r}: a comma list of integer percentages, e.g. 0,10,20")
    try:
        rows = studies.plan(a.study, a.policy or None, a.no_prompt or None,
                            (a.lt or None, a.lt_lo or None, a.lt_lo_lp or None), noise)
    except ValueError as e:
        _fail(str(e))
    shard, n_shards = crayon_eval.parse_shard(a.shard)
    if a.report_only and n_shards > 1:
        _fail(f"--report-only with --shard {a.shard}: the table reads every shard's records; "
              "drop --shard")
    out = _cli.check_writable(a.out)
    folders = {"finger": out, "suction": out / studies.GRIPPER_SUBDIR}
    todo = studies.sweeps(rows)
    for gripper, specs in todo.items():
        if a.report_only:
            if not folders[gripper].is_dir():
                _fail(f"--report-only: {folders[gripper]} does not exist; run the study "
                      "(without --report-only) first")
            continue
        print(f"== {a.study}: {gripper} sweep into {folders[gripper]}", flush=True)
        crayon_eval.main(_eval_argv(a, specs, folders[gripper], gripper))
    if n_shards > 1:
        print(f"== {a.study}: shard {shard}/{n_shards} swept; when every shard is done, "
              "write the table with --report-only (same arguments, no --shard)")
        return
    records = {g: harness.load_records(folders[g]) for g in todo}
    try:
        table = studies.study_table(rows, records, a.preset)
    except KeyError as e:
        _fail(str(e.args[0]))
    comparisons = studies.compare(table)
    summary = _run_info(out)
    command = "python -m experiments.studies " + " ".join(sys.argv[1:] if argv is None
                                                          else argv)
    head = (f"Study `{a.study}`, preset `{a.preset}`, trial set `{a.trialset}`, device "
            f"{summary.get('device', '?')}, backend {summary.get('backend', '?')}, code "
            f"{code}, {datetime.date.today().isoformat()}.\n"
            f"Command: `{command}`\n\n")
    md = head + studies.markdown(table, comparisons) + "\n"
    write_atomic(out / f"study_{a.study}.md", md.encode())
    write_atomic(out / f"study_{a.study}.json", json.dumps(
        dict(study=a.study, preset=a.preset, command=command, device=summary.get("device"),
             code=code, rows=table, comparisons=comparisons), indent=1).encode())
    if a.study in ("level", "noise"):
        studies.plot_curves(table, out / f"study_{a.study}.png",
                            "prompt level (a..d)" if a.study == "level"
                            else "direction noise (%)", f"{a.study} study, {a.preset}")
    print("\n" + md)
    print(f"wrote {out}/study_{a.study}.md/.json")


if __name__ == "__main__":
    main()
