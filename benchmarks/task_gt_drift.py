"""Why a long-horizon trial has no GT that does the task: the part's own motion after let-go.

For every held trial of an ``eval-tasks`` folder whose group has a task GT (``task_gt/``), the
object is put at the stage boundary the GT reached (target joint + the GT's boundary delta,
the hand parked) and left alone for 1 s (``native.settle_object_qpos``): its drift is the
target joint's change there. A part that is not in balance when let go (a lid, joint damping
10 and no stiffness: PROTOCOL.md section 1) moves on by itself, and a push planned for where
it was let go meets it elsewhere. Reports, per split and category, GT-feasible and GT-failed
trials, how many of each drift by more than ``--tol`` (rad or m), and the failed ones' first
failed stage.

  python benchmarks/task_gt_drift.py --trialset-dir .trialset_large --assets mjcf_assets \\
      --records runs/eval_tasks_large_v2 --out benchmarks/raw/task_gt_drift_cpu_DATE.json
"""

from __future__ import annotations

import argparse
import collections
import json
import platform
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> dict:
    from crayon_jax import fileio
    from crayon_jax.eval import harness, task_eval, trialset
    from crayon_jax.sim import native, task_gt
    from crayon_jax.sim.plan import target_index
    from experiments._cli import git_hash

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--trialset-dir", required=True)
    p.add_argument("--assets", default="mjcf_assets")
    p.add_argument("--records", required=True, help="an eval-tasks --out folder")
    p.add_argument("--second", default="search-16", help="its key-frame 2 GT mode folder")
    p.add_argument("--level", default="d")
    p.add_argument("--tol", type=float, default=0.05, help="drift counted above this")
    p.add_argument("--device", default="cpu-2core")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    groups = task_eval.held_groups(trialset.load(Path(a.trialset_dir)))
    rows: dict = collections.defaultdict(lambda: collections.Counter())
    per_trial = []
    for g in groups:
        f = task_eval.gt_path(Path(a.records), a.level, g.index, a.second)
        if g.n == 0 or not f.is_file():
            continue
        gt = json.loads(f.read_text())
        scene = harness.scene_of(g, a.assets)
        qb = task_gt.boundary_qpos(scene, g.trials.object_qpos, gt["boundary_delta"])
        settled, _ = native.settle_object_qpos(scene, qb)
        j = target_index(scene)
        drift = settled[:, j] - qb[:, j]
        ok = task_eval.gt_feasible(gt)
        st = np.asarray(gt["stage_success"], bool)
        sign = np.asarray(g.trials.task_sign)
        for i in range(g.n):
            moved = abs(drift[i]) > a.tol
            r = rows[(g.split, g.category)]
            r["trials"] += 1
            r["gt_ok" if ok[i] else "gt_failed"] += 1
            if ok[i]:
                r["gt_ok_drift"] += int(moved)
            else:
                r["failed_stage1" if not st[i, 0] else "failed_stage2"] += 1
                r["gt_failed_drift"] += int(moved)
                # drifting on in stage 1's sense: the part keeps going where it was pulled
                r["gt_failed_drift_on"] += int(moved and drift[i] * sign[i] > 0)
            per_trial.append(dict(group=g.index, object=g.object_id, category=g.category,
                                  split=g.split, gt_ok=bool(ok[i]), drift=float(drift[i]),
                                  boundary_delta=float(gt["boundary_delta"][i]),
                                  sign=int(sign[i])))
        print(f"{g.object_id} {g.category}: {int(ok.sum())}/{g.n} GT ok, "
              f"{int((np.abs(drift) > a.tol).sum())} drift", flush=True)
    table = [dict(split=s, category=c, **r) for (s, c), r in sorted(rows.items())]
    for split in sorted({s for s, _ in rows}):
        tot = collections.Counter()
        for (s, _), r in rows.items():
            if s == split:
                tot.update(r)
        table.append(dict(split=split, category="all", **tot))
    git = git_hash()
    out = dict(command="python benchmarks/task_gt_drift.py " + " ".join(
        sys.argv[1:] if argv is None else argv), device=a.device, host=platform.node(),
        git=git, tol=a.tol, rows=table, trials=per_trial)
    fileio.write_json(Path(a.out), out)
    for r in table:
        if r["category"] == "all":
            print(json.dumps(r))
    return out


if __name__ == "__main__":
    main()
