"""Closed-loop multi-key-frame tasks: long-horizon (pull, let go, grasp again, push) or rotate.

  crayon-jax eval-tasks --trialset-dir .trialset_large --assets mjcf_assets \\
      --policy oracle,geometric,vla:runs/cpu_copy_d --level d --out runs/eval_tasks

Reads a built eval trial set (``crayon-jax eval --trialset ...`` builds one), keeps the trials
whose GT pose does not push with the fingertips (``eval.task_eval.held_groups``; ``--task
rotate``: every trial of a hinge joint), and runs every policy through both key-frames
(``eval/task_eval.py``) on native MuJoCo, resumable per (task, policy, group). Writes into
``--out``: ``table_<task>.md`` and ``rows_<task>.json`` (per split: trials, task and
per-stage success with Wilson 95 % intervals, failure reasons) and the records under
``task_records/`` (each group's task GT under ``task_gt/``). By default only trials whose
task GT succeeds are scored (``--count feasible``; ``--count all`` scores every one; with
``--margin F`` only those whose task GT clears every stage's threshold by F of it).
``--shard I/N`` runs only the groups with index % N == I (several processes on one GPU host,
as ``benchmarks/gpu_eval.sh tasks`` does) and writes no table; ``--report-only`` without
``--shard`` then tables every shard's records.
"""

from __future__ import annotations

import datetime
import json
import platform
import sys
import time
from pathlib import Path

from experiments import _cli
from experiments._env import write_atomic


def main(argv=None) -> dict:
    p = _cli.Parser(description="long-horizon task (two key-frames) in closed loop")
    p.add_argument("--trialset-dir", required=True, help="a built eval trial set folder")
    p.add_argument("--assets", default="mjcf_assets",
                   help="converted objects (for partnet trial sets)")
    p.add_argument("--policy", default="oracle,geometric,random",
                   help="comma list of policy specs (as crayon-jax eval)")
    p.add_argument("--level", default="d", choices=("a", "b", "c", "d"), help="prompt level")
    p.add_argument("--preset", default="strict_clear", help="scoring preset")
    p.add_argument("--ids", default="", help="only these object ids (comma list)")
    p.add_argument("--splits", default="test_seen,test_unseen", help="only these splits")
    p.add_argument("--max-groups", type=int, default=0, help="at most this many groups (0: all)")
    p.add_argument("--batch", type=int, default=32, help="VLA rows per call")
    from crayon_jax.constants import EVAL_TASKS, SECOND_CANDIDATES, TASK_COUNTS

    p.add_argument("--task", choices=EVAL_TASKS, default=EVAL_TASKS[0],
                   help="pull_regrasp_push (held GT grasps only) or rotate (hinge joints: "
                        "key-frame 2 = the part turned by the GT angle, the turn = the one "
                        "between the two answered poses)")
    _cli.add_second(p, SECOND_CANDIDATES)
    _cli.add_choice(p, "--count", TASK_COUNTS, TASK_COUNTS[0],
                    help="feasible: score only trials whose task GT (the oracle's key-frames) "
                         "does the task, as the primitive trial set holds GT-validated poses; "
                         "all: every held trial (the others are recorded either way)",
                    what="trials counted")
    p.add_argument("--margin", type=float, default=0.0,
                   help="with --count feasible: score only trials whose task GT clears every "
                        "stage's |dq| threshold by this fraction of it (as gt-tasks --margin; "
                        "1.0 = twice the threshold)")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing: the tables of the --out folder's records for --policy "
                        "(e.g. another --count or --margin; no model or simulator is loaded)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="", help="device label written to the output "
                   "(default: the device JAX runs on, sim.config.device_name())")
    p.add_argument("--shard", default="0/1",
                   help="I/N: run only the trial-set groups with index %% N == I (processes or "
                        "hosts sharing one --out) and write no table; when every shard is done, "
                        "--report-only (same arguments, no --shard) writes it")
    p.add_argument("--out", default="runs/eval_tasks")
    a = p.parse_args(argv)
    if a.margin < 0:
        p.error(f"--margin must be >= 0, got {a.margin}")
    out = _cli.check_writable(a.out)
    ts_dir = Path(a.trialset_dir)
    if not (ts_dir / "config.json").is_file():
        _cli.fail(f"--trialset-dir {ts_dir}: not a built trial set (no config.json); build one "
                  "with crayon-jax eval --trialset NAME")

    from crayon_jax.eval import policies as pol
    from crayon_jax.eval import task_eval, trialset
    from crayon_jax.sim import config
    from experiments.eval import load_vla, parse_shard

    shard, n_shards = parse_shard(a.shard)
    if a.report_only and n_shards > 1:
        _cli.fail(f"--report-only with --shard {a.shard}: the table reads every shard's "
                  "records; drop --shard")

    try:
        config.get_preset(a.preset)
        policies = {s: None if a.report_only else
                    pol.make_policy(s, load_model=load_vla, batch_size=a.batch)
                    for s in _cli.split_list(a.policy)}
    except (KeyError, ValueError) as e:
        _cli.fail(str(e))
    groups = trialset.load(ts_dir)
    ids, splits = set(_cli.split_list(a.ids)), set(_cli.split_list(a.splits))
    groups = [g for g in groups if (not ids or g.object_id in ids) and g.split in splits]
    if a.max_groups:
        groups = groups[: a.max_groups]
    if not groups:
        _cli.fail(f"no group of {ts_dir} matches --ids {a.ids!r} --splits {a.splits!r}")
    groups = [g for g in groups if g.index % n_shards == shard]
    # rotate turns with the grasp (no reversal): every GT pose of a hinge group is a trial
    held = groups if a.task == "rotate" else task_eval.held_groups(groups)
    git = _cli.git_hash()  # the code this run imports, read before the run
    t0 = time.time()
    try:
        ran = 0 if a.report_only else task_eval.run(
            held, policies, level=a.level, preset=a.preset, out_dir=out, assets_root=a.assets,
            seed=a.seed, second=a.second, second_candidates=a.second_candidates, task=a.task)
    except ValueError as e:
        if "mesh hulls" not in str(e):
            raise
        _cli.fail(f"{e}; --second search needs converted objects: use --second carried for "
                  "fixture trial sets")
    if n_shards > 1:
        print(f"== eval-tasks {a.task}: shard {shard}/{n_shards} ran {ran} record(s); when every "
              "shard is done, write the table with --report-only (same arguments, no --shard)")
        return dict(meta=dict(shard=a.shard, runs=ran), rows=[])
    keep = {g.index for g in held}
    recs = [r for r in task_eval.load_records(out)
            if r["group"] in keep and r["policy"] in policies and r["level"] == a.level
            and r.get("task") == a.task
            and r.get("second", "carried") == ("carried" if a.task == "rotate" else
                                               task_eval.second_label(a.second,
                                                                      a.second_candidates))]
    if a.report_only and not recs:
        _cli.fail(f"--report-only: {out} holds no {a.task} records of --policy {a.policy!r} at "
                  f"level {a.level}; run eval-tasks without --report-only first")
    try:
        rows = task_eval.summarize(recs, count=a.count, margin=a.margin,
                                   min_delta=config.get_preset(a.preset).success.min_delta)
    except ValueError as e:
        _cli.fail(f"--margin: {e}")
    meta = dict(command="crayon-jax eval-tasks " + " ".join(sys.argv[2:] if argv is None
                                                              else argv),
                date=datetime.date.today().isoformat(),
                device=a.device or config.device_name(), host=platform.node(),
                git=git, preset=a.preset, level=a.level, task=a.task,
                second="carried" if a.task == "rotate" else a.second, count=a.count,
                margin=a.margin,
                groups=len(held),
                trials_in_groups=sum(g.n for g in groups), trials_held=sum(g.n for g in held),
                runs=ran, wall_s=round(time.time() - t0))
    write_atomic(out / f"rows_{a.task}.json", json.dumps(dict(meta=meta, rows=rows), indent=1)
                 .encode())
    table = task_eval.markdown(rows)
    write_atomic(out / f"table_{a.task}.md", table.encode())
    print(table, end="")
    return dict(meta=meta, rows=rows)


if __name__ == "__main__":
    main()
