"""Ground truth of the rotate and long-horizon tasks on converted objects, MJX vs native.

  python -m experiments.gt_tasks --assets mjcf_assets --ids 7236,101612,20453 \\
      --mjx-ids 7236,20453 --out runs/gt_tasks/tasks.json

Per object, movable joint and task (finger grasp; rotate on revolute joints only; tasks
rotate, pull_push = pull then push holding on, pull_regrasp_push = pull, let go, grasp again,
push; ``sim/tasks.py``):
1. ``--candidates`` surface-sampled primitive GT trials (partnet.surface_trials, state
   settled; rotate mixed open/close, the others pull) are run as primitives on native
   MuJoCo; the successful ones are the validated grasps (labelling by search, PROTOCOL.md
   §4); the first ``--keep`` are kept (rotate: half opening, half closing turns where there
   are enough; the pull-then-push tasks: only held grasps, unit(z) . M <=
   ``--max-approach-cos`` (``task_gt.held_grasp``), since a pull made by pushing the part
   with the fingertips, approach along M, cannot be reversed with the same grasp: the hand
   is behind the part; a grasp pulled straight back, z . M near -1, is kept;
   pull_regrasp_push with ``--stage1 task``, the default: only grasps whose stage 1 alone,
   pull then let go and back off, also succeeds, since that is key-frame 1's step: a lid
   pulled open falls shut when let go).
2. Each kept grasp gets the task's GT second key-frame (``sim/task_gt.py``: from the joint;
   the re-grasp pose from where the part is once the hand has let go) and runs as the
   task on native MuJoCo: **GT success** = the fraction of kept grasps whose task succeeds
   (strict rule per stage). The same task on every candidate (unvalidated) is reported
   beside it.
3. For objects in ``--mjx-ids``, the first ``--mjx-trials`` kept task trials also run on MJX
   and are compared with native (success, reason per stage, |dq|). With ``--margin F`` > 0
   the compared trials are the first robust ones instead: native success with every
   stage's joint motion >= (1 + F) x the preset's ``min_delta`` (``task_gt.clears_margin``;
   the robust task GT), so engine differences smaller than F x the threshold cannot flip a
   compared trial that native passes.
Writes one JSON (meta: command, date, device, git hash; rows; summary with Wilson intervals).
"""

from __future__ import annotations

import datetime
import json
import pathlib
import platform
import sys
import time
from collections import defaultdict

from experiments import _cli
from experiments._env import write_atomic


def _parse_ids(text: str) -> list[str]:
    return [s.strip() for s in text.split(",") if s.strip()]


def _counts(names) -> dict[str, int]:
    out: dict[str, int] = {}
    for n in names:
        out[n] = out.get(n, 0) + 1
    return out


def _own_second(scene, run, tt, found):
    """``tt`` (pull_regrasp_push TaskTrials ``[m]``) with each carried key-frame 2
    (``found == 0``) carried instead by the joint change of ``run``'s own stage 1."""
    import jax
    import numpy as np

    from crayon_jax.sim import task_gt

    fd = task_gt.boundary_delta(run, tt.trial)
    own = jax.jit(jax.vmap(lambda t, dq: task_gt.regrasp_pose(scene, t, dq)))(tt.trial, fd)
    keep = jax.numpy.asarray(np.asarray(found) == 0)
    second = jax.tree_util.tree_map(
        lambda a, b: jax.numpy.where(keep.reshape((-1,) + (1,) * (a.ndim - 1)), a, b),
        own, tt.second)
    return tt.replace(second=second)


def main(argv=None) -> dict:
    p = _cli.Parser(description="GT success of rotate / pull_push; MJX vs native")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects (crayon-convert)")
    p.add_argument("--ids", default="",
                   help="comma-separated object ids (default: every converted object of "
                        "--splits in the shared split file)")
    p.add_argument("--splits", default="test_seen,test_unseen",
                   help="splits used when --ids is empty")
    p.add_argument("--tasks", default="rotate,pull_push,pull_regrasp_push")
    p.add_argument("--preset", default="strict")
    p.add_argument("--candidates", type=int, default=64, help="primitive GT candidates per joint")
    p.add_argument("--keep", type=int, default=16, help="validated grasps kept per joint")
    p.add_argument("--mjx-ids", default="", help="objects also run on MJX (comma-separated)")
    p.add_argument("--mjx-trials", type=int, default=8, help="task trials per MJX scene")
    p.add_argument("--max-approach-cos", type=float, default=0.5,
                   help="pull_push, pull_regrasp_push: keep validated grasps with "
                        "unit(z) . M <= this (held grasps, task_gt.held_grasp)")
    _cli.add_second(p, 64)
    p.add_argument("--stage1", choices=("task", "primitive"), default="task",
                   help="pull_regrasp_push's first key-frame GT: validated as the task's own "
                        "stage 1 (pull, let go, back off: a lid that falls shut when let go "
                        "fails it) as well as the primitive (task), or as the primitive only")
    p.add_argument("--margin", type=float, default=0.0,
                   help="robust task GT: compare MJX with native on the kept trials whose "
                        "native stages all move the joint >= (1 + MARGIN) x min_delta "
                        "(0: the first kept trials, as before)")
    p.add_argument("--seed", type=int, default=0)
    _cli.add_set(p, "SimConfig (both backends)", "mjx_line_contacts=true iterations=8")
    p.add_argument("--device", default="cpu-2core", help="device label written to the JSON")
    p.add_argument("--out", default="runs/gt_tasks/tasks.json")
    a = p.parse_args(argv)
    for name in ("candidates", "keep", "mjx_trials"):
        if getattr(a, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if a.margin < 0:
        p.error(f"--margin must be >= 0, got {a.margin}")
    from crayon_jax.sim import config

    sim_over = _cli.overrides(config.SimConfig, a.set, "sim config")
    _cli.check_writable(pathlib.Path(a.out).parent)
    assets = pathlib.Path(a.assets)
    if not assets.is_dir():
        p.error(f"--assets {assets} is not a folder; convert the dataset first (crayon-convert)")

    import jax
    import numpy as np

    from crayon_jax.constants import REASONS
    from crayon_jax.data.splits import load_splits
    from crayon_jax.eval.metrics import wilson_interval
    from crayon_jax.sim import native, partnet, task_gt, tasks

    task_list = _parse_ids(a.tasks)
    try:
        for t in task_list:
            tasks.check_task(t)
        proto = config.get_preset(a.preset).with_sim(**sim_over)
    except (ValueError, KeyError) as e:
        p.error(str(e))
    known = set(partnet.list_assets(assets))
    if a.ids:
        ids = _parse_ids(a.ids)
    else:
        want = set(_parse_ids(a.splits))
        ids = sorted((k for k, v in load_splits().items() if v["split"] in want and k in known),
                     key=int)
    missing = [i for i in ids if i not in known]
    if missing:
        p.error(f"objects {missing} are not converted objects with status ok under {assets} "
                f"({len(known)} are)")
    mjx_ids = set(_parse_ids(a.mjx_ids))
    if mjx_ids - set(ids):
        p.error(f"--mjx-ids {sorted(mjx_ids - set(ids))} are not in --ids")

    rows = []
    t_start, git = time.time(), _cli.git_hash()  # the code this run imported, not a later HEAD
    for oid in ids:
        asset = partnet.load_asset(assets, oid)
        for ji, j in enumerate(asset.joints):
            sc = partnet.object_scene(asset, j["name"], sim=proto.sim)
            samples = partnet.link_surface_samples(sc, seed=a.seed)
            prim = native.make_native_rollout_fn(sc, proto)
            for task in task_list:
                row = dict(object=oid, category=asset.category, joint=j["name"],
                           type=j["type"], label=(j.get("semantic") or {}).get("label"),
                           task=task)
                if task == "rotate" and sc.target_type != "hinge":
                    continue  # a slide joint has no rotation axis
                # the draw depends on (seed, object, joint, task) only, not on which other
                # objects or tasks the run holds (before 2026-12-18 it counted earlier rows)
                key = jax.random.fold_in(jax.random.fold_in(jax.random.fold_in(
                    jax.random.PRNGKey(a.seed), int(oid) % 100003), ji),
                    tasks.TASK_KINDS.index(task))
                cand = partnet.surface_trials(key, sc, samples, a.candidates,
                                              task="mixed" if task == "rotate" else "pull")
                ok = np.asarray(prim(cand).success)
                row.update(candidates=a.candidates, grasps_ok=int(ok.sum()))
                sign = np.asarray(cand.task_sign)
                nat_fn = native.make_native_task_rollout_fn(sc, proto, task)
                fd = None
                if task == "pull_regrasp_push":
                    # stage 1 alone; the re-grasp's GT pose is its grasp where the part is
                    # after the let-go
                    s1 = task_gt.first_stage(nat_fn, cand)
                    fd = np.asarray(s1.joint_delta)
                    s1_ok = np.asarray(s1.success)
                    row["grasps_ok_stage1_failed"] = int((ok & ~s1_ok).sum())
                    if a.stage1 == "task":
                        ok = ok & s1_ok
                if task != "rotate":
                    # held grasps only: a pull made by pushing the part with the fingertips
                    # (approach along M) cannot be reversed by moving back (module doc)
                    held = task_gt.held_grasp(cand.pose, a.max_approach_cos)
                    row["grasps_ok_not_held"] = int((ok & ~held).sum())
                    ok = ok & held
                    idx = np.nonzero(ok)[0][: a.keep]
                else:  # open and close turns in equal shares where the grasps allow
                    half = [np.nonzero(ok & (sign == s))[0] for s in (1.0, -1.0)]
                    n_open = min(len(half[0]), max(a.keep // 2, a.keep - len(half[1])))
                    idx = np.sort(np.concatenate([half[0][:n_open],
                                                  half[1][: a.keep - n_open]]))
                row.update(kept=len(idx), kept_open=int((sign[idx] > 0).sum()))
                all_tt = task_gt.task_trials(sc, proto.sim, cand, task, first_delta=fd)
                nat_all = nat_fn(all_tt)
                row["unvalidated_rate"] = float(np.mean(nat_all.success))
                if not len(idx):
                    rows.append(row)
                    continue
                kept = jax.tree_util.tree_map(lambda x, i=idx: x[i], all_tt)
                if task == "pull_regrasp_push" and a.second == "search":
                    second, found = task_gt.search_second(
                        jax.random.fold_in(key, 1), sc, samples, prim, kept.trial,
                        kept.second, fd[idx], a.second_candidates)
                    kept = kept.replace(second=jax.tree_util.tree_map(jax.numpy.asarray,
                                                                      second))
                    row.update(second_carried=int((found == 0).sum()),
                               second_searched=int((found > 0).sum()),
                               second_none=int((found < 0).sum()))
                nat = nat_fn(kept)
                succ = np.asarray(nat.success)
                if "second_none" in row:
                    row["success_second_validated"] = int(succ[found >= 0].sum())
                row.update(success=int(succ.sum()),
                           success_open=int(succ[sign[idx] > 0].sum()),
                           reasons=_counts(REASONS[r] for r in np.asarray(nat.reason)),
                           failed_stage=_counts(str(s) for s in np.asarray(nat.failed_stage)),
                           stage_dq_mean=np.asarray(nat.stages.joint_delta).mean(0).round(4)
                           .tolist())
                # the trials MJX is compared on: the first kept ones, or (--margin) the
                # first robust ones (native clears every stage's threshold by the margin)
                robust = task_gt.clears_margin(nat, proto.success.min_delta, a.margin)
                if a.margin > 0:
                    row["robust"] = int(robust.sum())
                cmp_idx = (np.nonzero(robust)[0] if a.margin > 0
                           else np.arange(len(idx)))[: a.mjx_trials]
                if oid in mjx_ids and len(cmp_idx):
                    m = len(cmp_idx)
                    sub = jax.tree_util.tree_map(lambda x, i=cmp_idx: x[i], kept)
                    t0 = time.time()
                    mj_fn = tasks.make_task_rollout_fn(sc, proto, task)
                    mj = mj_fn(sub)
                    jax.block_until_ready(mj.success)
                    nsub = jax.tree_util.tree_map(lambda x, i=cmp_idx: x[i], nat)
                    s_m, s_n = np.asarray(mj.success), np.asarray(nsub.success)
                    both = s_m & s_n
                    dq = np.abs(np.asarray(mj.stages.joint_delta)
                                - np.asarray(nsub.stages.joint_delta))
                    row["mjx"] = dict(
                        trials=m, wall_s=round(time.time() - t0, 1),
                        success_mjx=int(s_m.sum()), success_agree=int((s_m == s_n).sum()),
                        stage_reason_agree=int(np.all(np.asarray(mj.stages.reason)
                                                      == np.asarray(nsub.stages.reason),
                                                      axis=1).sum()),
                        max_dq_diff_both_ok=float(dq[both].max()) if both.any() else None,
                        max_dq_diff=float(dq.max()),
                        # where the backends disagree: each one's stage reasons and motion
                        mismatch=[dict(trial=int(i), native=[REASONS[int(r)] for r in
                                                             np.asarray(nsub.stages.reason)[i]],
                                       mjx=[REASONS[int(r)] for r in
                                            np.asarray(mj.stages.reason)[i]],
                                       dq_native=np.asarray(nsub.stages.joint_delta)[i]
                                       .round(4).tolist(),
                                       dq_mjx=np.asarray(mj.stages.joint_delta)[i]
                                       .round(4).tolist())
                                  for i in np.nonzero(s_m != s_n)[0]])
                    if task == "pull_regrasp_push":
                        # key-frame 2 carried to where MJX's own stage 1 left the part (the
                        # closed loop renders that state); searched samples stay as they are
                        own = _own_second(sc, mj_fn, sub, found[cmp_idx] if "second_none"
                                          in row else np.zeros(m, int))
                        s_o = np.asarray(mj_fn(own).success)
                        row["mjx"].update(success_agree_own_kf2=int((s_o == s_n).sum()),
                                          success_mjx_own_kf2=int(s_o.sum()))
                rows.append(row)
                print(f"{oid} {asset.category} {j['name']} {task}: grasps {row['grasps_ok']}/"
                      f"{a.candidates}, GT {row['success']}/{row['kept']}"
                      + (f", mjx agree {row['mjx']['success_agree']}/{row['mjx']['trials']}"
                         if "mjx" in row else ""), flush=True)

    summary = {}
    for task in task_list:
        rs = [r for r in rows if r["task"] == task]
        n = sum(r["kept"] for r in rs)
        k = sum(r.get("success", 0) for r in rs)
        lo, hi = wilson_interval(k, n)
        cats = defaultdict(lambda: [0, 0])
        reasons: dict[str, int] = defaultdict(int)
        for r in rs:
            cats[r["category"]][0] += r.get("success", 0)
            cats[r["category"]][1] += r["kept"]
            for name, c in r.get("reasons", {}).items():
                reasons[name] += c
        mj = [r["mjx"] for r in rs if "mjx" in r]
        mn = sum(x["trials"] for x in mj)
        n_open = sum(r.get("kept_open", 0) for r in rs)
        k_open = sum(r.get("success_open", 0) for r in rs)
        second = {f: sum(r.get(f, 0) for r in rs) for f in
                  ("second_carried", "second_searched", "second_none",
                   "success_second_validated", "grasps_ok_stage1_failed")
                  } if task == "pull_regrasp_push" else {}
        robust = ({"robust": sum(r.get("robust", 0) for r in rs), "margin": a.margin}
                  if a.margin > 0 else {})
        summary[task] = dict(**second, **robust,
            joints=len(rs), joints_with_grasp=sum(r["kept"] > 0 for r in rs), trials=n,
            gt_success=k / n if n else None, wilson95=[lo, hi],
            open=dict(success=k_open, trials=n_open),
            close=dict(success=k - k_open, trials=n - n_open),
            unvalidated_rate=(sum(r["unvalidated_rate"] * r["candidates"] for r in rs)
                              / max(sum(r["candidates"] for r in rs), 1)),
            per_category={c: dict(success=v[0], trials=v[1]) for c, v in sorted(cats.items())},
            reasons=dict(reasons),
            mjx=dict(scenes=len(mj), trials=mn,
                     success_agree=(sum(x["success_agree"] for x in mj) / mn) if mn else None,
                     stage_reason_agree=(sum(x["stage_reason_agree"] for x in mj) / mn)
                     if mn else None,
                     **({"success_agree_own_kf2": sum(x["success_agree_own_kf2"] for x in mj)
                         / mn} if mn and all("success_agree_own_kf2" in x for x in mj)
                        else {}),
                     max_dq_diff_both_ok=max((x["max_dq_diff_both_ok"] or 0.0) for x in mj)
                     if mj else None))
    result = dict(
        meta=dict(command="python -m experiments.gt_tasks " + " ".join(
            sys.argv[1:] if argv is None else argv),
            date=datetime.date.today().isoformat(), device=a.device, host=platform.node(),
            git=git, preset=a.preset, args=vars(a), wall_s=round(time.time() - t_start)),
        summary=summary, rows=rows)
    write_atomic(pathlib.Path(a.out), json.dumps(result, indent=1).encode())
    for task, s in summary.items():
        print(f"{task}: GT {s['gt_success']} {s['wilson95']} over {s['trials']} trials of "
              f"{s['joints_with_grasp']}/{s['joints']} joints; MJX agree {s['mjx']}")
    return result


if __name__ == "__main__":
    main()
