"""Closed-loop evaluation of the long-horizon and rotate tasks as key-frame sequences (issue 18).

The task is ``pull_regrasp_push`` (``sim/tasks.py``): pull in the trial's sign s, let go,
back off, grasp again, push in sign -s, in one rollout. A policy sees two key-frames, as in
the paper's key-frame sequences, each a render with the GT crayons of that step drawn at the
prompt level and that step's question:

1. Key-frame 1: the trial set's view (its scene state, camera and GT pose) -> policy -> pose 1.
2. The task runs (native MuJoCo) with pose 1 and a placeholder second key-frame up to the
   stage boundary, where the hand has let go and backed off. The controls up to there do not
   depend on the second key-frame, so this is the state the full rollout reaches too
   (``task_gt.boundary_delta``).
3. Key-frame 2: the scene rendered at that state from the same camera; its GT pose is the
   trial's GT grasp carried by the part to that state (``task_gt.regrasp_pose``) and, with
   ``second="search"`` (default), validated there: kept if it pushes the part back as a
   primitive, else replaced by the first of 16 surface samples that does
   (``task_gt.search_second``, the labelling by search that made key-frame 1's GT), asked
   with the reversed sign -> policy -> pose 2.
4. The task runs with both poses -> ``TaskOutcome``; success = both stages (strict rule per
   stage). A trial whose key-frame 2 GT contact is outside the camera image cannot be
   prompted there: it is recorded (``kf2_in_view`` False) and not counted, and ``summarize``
   reports how many (the search only accepts in-view samples). A prediction-stage failure
   (``unparsed``, ``off_object``, ``no_depth``) of either key-frame fails the trial with that
   reason; nothing else is left out.

**rotate** (``task="rotate"``, ``evaluate_rotate_group``): key-frame 2 is the part turned by
the GT angle with the GT grasp carried there, and the turn between the two answered poses
runs as the rotate task (``predicted_rotation``).

**Which trials count** (``summarize(count=...)``): a trial-set GT pose was validated as a
primitive, not as the task. Let go part-way, a lid that is not in balance falls on (joint
damping 10, no stiffness: PROTOCOL.md section 1), so some trials have no GT key-frame
sequence that does the task. Per group, the task's GT (the ``oracle`` policy: the GT pose at
key-frame 1, the GT of key-frame 2 at the state it leaves, with the same PRNG key) runs
once (``gt_path``, policy-independent); every record carries its ``gt_success``, and
``count="feasible"`` (default) scores only the trials whose GT does the task, as the
primitive trial set holds only GT-validated poses; ``"all"`` scores every trial. On the
feasible trials the oracle succeeds by definition; the feasible share is the GT's rate.

The trials are the trial set's GT poses that do not move the part by pushing it with the
fingertips (``held_groups``: unit(z) . M <= 0.5): such a stage 1 (approach along M) cannot
be reversed with the same grasp, while a pull straight back from a grasp (z . M near -1, a
handle) is reversed by pushing; ``experiments/gt_tasks.py`` keeps the same grasps. Records
are written per (policy, level, group) as JSON, atomically; a rerun skips finished ones.
``summarize`` pools them per split with Wilson 95 % intervals.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax import fileio, geometry
from crayon_jax.constants import (
    EVAL_TASKS,
    REASON_ID,
    REASONS,
    SECOND_CANDIDATES,
    SECOND_MODES,
    TASK_COUNTS,
)
from crayon_jax.eval import harness
from crayon_jax.eval import policies as pol
from crayon_jax.eval.metrics import wilson_interval
from crayon_jax.eval.trialset import Group
from crayon_jax.sim import task_gt
from crayon_jax.types import Camera, Pose, RotationKeyFrame

TASK = "pull_regrasp_push"


def held_groups(groups: list[Group], max_cos: float = task_gt.MAX_APPROACH_COS
                ) -> list[Group]:
    """The groups with only their GT poses that do not push with the fingertips
    (``task_gt.held_grasp``: unit(z) . M <= ``max_cos``), same order."""
    out = []
    for g in groups:
        keep = task_gt.held_grasp(g.trials.pose, max_cos)
        out.append(dataclasses.replace(
            g, trials=jax.tree_util.tree_map(lambda x, k=keep: np.asarray(x)[k], g.trials),
            robust_frac=np.asarray(g.robust_frac)[keep], view=np.asarray(g.view)[keep]))
    return out


def second_label(second: str, candidates: int = SECOND_CANDIDATES) -> str:
    """Key-frame 2's GT mode as records name it: ``carried`` or ``search-<candidates>``."""
    return second if second == "carried" else f"{second}-{candidates}"


def record_path(out_dir: Path, spec: str, level: str, index: int, second: str = "search-16",
                task: str = TASK) -> Path:
    """Where the task records of (policy, level, group) live, per task and key-frame-2 GT
    mode (``second_label``; rotate: always ``carried``)."""
    return (Path(out_dir) / "task_records" / task / second / harness.slug(spec) / level
            / f"group_{index:05d}.json")


GT_SPEC = "oracle"  # the task's GT key-frames are the oracle policy's answers
# a record's fields that are not a result (the rest is ``_evaluate``'s output)
_META = ("policy", "level", "preset", "task", "second", "group", "object", "category",
         "joint", "split", "gt_success")


def gt_path(out_dir: Path, level: str, index: int, second: str = "search-16",
            task: str = TASK) -> Path:
    """Where a group's task GT record lives (the oracle's run, ``gt_success`` of the
    records); beside ``task_records``, so ``load_records`` does not list it as a policy."""
    return (Path(out_dir) / "task_gt" / task / second / level / f"group_{index:05d}.json")


def in_view(group: Group, pose: Pose, rows=None) -> np.ndarray:
    """Whether each pose's contact is inside the image of its trial's camera (in front of it),
    so its prompt can be drawn and asked: ``bool [M]`` for poses ``[M]`` of trials ``rows``
    (default: one pose per trial of the group)."""
    from crayon_jax.prompts import draw

    cam = jax.tree_util.tree_map(np.asarray, group.trials.camera)
    if rows is not None:
        cam = jax.tree_util.tree_map(lambda x: x[np.asarray(rows)], cam)
    cam = Camera(K=jnp.asarray(cam.K), world_from_cam=jnp.asarray(cam.world_from_cam))
    pose = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), pose)
    return np.asarray(draw.prompt_from_pose(pose, cam).valid[..., 0])


def _second_view(group: Group, qpos, pose: Pose, sign) -> tuple[Group, np.ndarray]:
    """Key-frame 2's group (object state ``qpos``, GT ``pose``, task ``sign``) and which
    trials can be prompted there (``in_view``); the others get key-frame 1's GT pose as a
    placeholder prompt and are excluded from the scores."""
    t = group.trials
    pose = jax.tree_util.tree_map(np.asarray, pose)
    ok = in_view(group, pose)
    pose = jax.tree_util.tree_map(lambda a, b: np.where(ok[:, None], a, np.asarray(b)), pose,
                                  t.pose)
    return dataclasses.replace(group, trials=t.replace(
        object_qpos=qpos, pose=pose, task_sign=np.asarray(sign))), ok


def _answer(policy: pol.Policy, group: Group, renders: dict, level: str, key) -> pol.Answer:
    """The policy's answers on the group's views (``renders``: ``harness.render_group``)
    prompted at ``level``."""
    return policy(harness.make_view(group, renders, level), key)


def evaluate_task_group(group: Group, policy: pol.Policy, level: str, scene, sim, run,
                        key: jax.Array, search=None, frames: dict | None = None) -> dict:
    """Both key-frames of every trial of one group (module doc), scored.

    Args:
      group: a stored trial-set group (its trials are key-frame 1); policy: a Policy;
      level: prompt level; scene: the group's finger-gripper Scene; sim: the preset's
      SimConfig; run: the scene's ``native.make_native_task_rollout_fn(scene, preset,
      TASK)``; key: PRNG key; search: ``None`` (key-frame 2's GT = the carried grasp) or
      ``(prim, samples, n_cand)`` for ``task_gt.search_second`` (the scene's native primitive
      rollout, its target link's surface samples, candidates per trial); frames: key-frame
      1's renders (``harness.render_group``; rendered here when None; ``run`` renders them
      once for every policy).

    Returns:
      host arrays: ``success [N]``, ``stage_success [N, 2]``, ``stage_reason [N, 2]`` (int,
      prediction-stage reasons override), ``joint_delta [N, 2]``, ``boundary_delta [N]``,
      ``pred_reason [N, 2]``, ``second_found [N]`` (``task_gt.search_second``; 0 with no
      search).
    """
    from crayon_jax.sim import tasks

    t = group.trials
    k1, k2, k3 = jax.random.split(key, 3)
    frames = harness.render_group(scene, group) if frames is None else frames
    a1 = _answer(policy, group, frames, level, k1)
    first = t.replace(pose=harness.safe_pose(a1))
    delta = np.asarray(task_gt.boundary_delta(run, first))
    gt2 = task_gt.task_trials(scene, sim, t, TASK, first_delta=delta).second
    found = np.zeros(len(delta), np.int32)
    if search is not None:
        prim, samples, n_cand = search
        gt2, found = task_gt.search_second(
            k3, scene, samples, prim, t, gt2, delta, n_cand,
            accept=lambda pose, rows: in_view(group, pose, rows))
    g2, seen = _second_view(group, task_gt.boundary_qpos(scene, t.object_qpos, delta), gt2,
                            -np.asarray(t.task_sign))
    a2 = _answer(policy, g2, harness.render_group(scene, g2), level, k2)
    out = run(tasks.as_task_trials(first, second=harness.safe_pose(a2)))
    pred = np.stack([np.asarray(a1.reason), np.asarray(a2.reason)], 1).astype(np.int32)
    reason = np.where(pred != 0, pred, np.asarray(out.stages.reason))
    stage_ok = np.asarray(out.stages.success) & (pred == 0)
    return dict(success=stage_ok.all(1), stage_success=stage_ok, stage_reason=reason,
                joint_delta=np.asarray(out.stages.joint_delta), boundary_delta=delta,
                pred_reason=pred, second_found=found, kf2_in_view=seen)


@jax.jit
@jax.vmap
def _turns(a: Pose, b: Pose) -> RotationKeyFrame:
    turns = [geometry.rotation_between_poses(a.contact, a.up, a.forward, b.contact, b.up,
                                             sy * b.forward) for sy in (1.0, -1.0)]
    flip = turns[1][2] < turns[0][2]
    return RotationKeyFrame(*(jnp.where(flip, y, x) for x, y in zip(*turns, strict=True)))


def predicted_rotation(p1: Pose, p2: Pose) -> RotationKeyFrame:
    """The rotate task's turn from two answered key-frame poses ``[N]``.

    ``geometry.rotation_between_poses`` per trial, with pose 2's finger axis y taken in
    whichever sign gives the smaller turn (a parallel gripper is the same grasp with y and
    -y; the answers need not agree on it).
    """
    f = lambda p: jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float32), p)  # noqa: E731
    return _turns(f(p1), f(p2))


@dataclasses.dataclass(frozen=True)
class RotateFrames:
    """The policy-independent part of one hinge group's rotate evaluation (``rotate_frames``).

    Attributes:
      gt: the GT turn ``RotationKeyFrame [N]`` (``task_gt.task_trials``); first: key-frame 1's
      renders; second: key-frame 2's group (part turned, the carried GT grasp as its pose);
      second_renders: its renders; in_view: ``bool [N]``, key-frame 2's GT contact in the image.
    """

    gt: RotationKeyFrame
    first: dict
    second: Group
    second_renders: dict
    in_view: np.ndarray


def rotate_frames(group: Group, scene, sim) -> RotateFrames:
    """Both key-frames of the rotate task on one hinge group, rendered once for all policies.

    Key-frame 1 is the trial set's view; key-frame 2 is the scene rendered with the part
    turned by the GT angle (``task_gt.rotate_keyframe``: about the hinge, in the trial's
    sign, at most 0.4 rad) and the trial's GT grasp carried there (``task_gt.carried_pose``)
    drawn as its prompt: the end-effector pose after the rotation, the paper's second
    key-frame.
    """
    t = group.trials
    gt = task_gt.task_trials(scene, sim, t, "rotate").rotation
    angle = np.asarray(gt.angle)
    sign = np.asarray(t.task_sign)
    pose2 = jax.jit(jax.vmap(lambda tr, d, sg: task_gt.carried_pose(scene, tr, d, sg)))(
        t, jnp.asarray(angle), jnp.asarray(sign))
    g2, seen = _second_view(group, task_gt.boundary_qpos(scene, t.object_qpos, angle), pose2,
                            sign)
    return RotateFrames(gt=gt, first=harness.render_group(scene, group), second=g2,
                        second_renders=harness.render_group(scene, g2), in_view=seen)


def evaluate_rotate_group(group: Group, policy: pol.Policy, level: str, scene, sim, run,
                          key: jax.Array, frames: RotateFrames | None = None) -> dict:
    """Both key-frames of the rotate task on every trial of one hinge group, scored.

    The policy answers both key-frames (``rotate_frames``); the turn between its two poses
    (``predicted_rotation``) runs as the rotate task from pose 1.

    Args:
      as ``evaluate_task_group``, with ``run`` the scene's native ``rotate`` task rollout and
      ``frames`` the group's ``rotate_frames`` (made here when None).

    Returns:
      host arrays: ``success [N]``, ``stage_success [N, 1]``, ``stage_reason [N, 1]``,
      ``joint_delta [N, 1]``, ``pred_reason [N, 2]``, and the predicted turn against the GT
      one: ``axis_err_deg [N]`` (between axes, after aligning their signs with the angles'),
      ``angle_err [N]`` (rad, signed turn about the GT axis), ``pivot_err [N]`` (distance of
      the predicted pivot from the GT hinge line, m).
    """
    from crayon_jax.sim import tasks

    t = group.trials
    fr = rotate_frames(group, scene, sim) if frames is None else frames
    k1, k2 = jax.random.split(key)
    a1 = _answer(policy, group, fr.first, level, k1)
    a2 = _answer(policy, fr.second, fr.second_renders, level, k2)
    gt, angle, seen = fr.gt, np.asarray(fr.gt.angle), fr.in_view
    p1, p2 = harness.safe_pose(a1), harness.safe_pose(a2)
    rot = predicted_rotation(p1, p2)
    out = run(tasks.as_task_trials(t.replace(pose=p1), rotation=rot))
    pred = np.stack([np.asarray(a1.reason), np.asarray(a2.reason)], 1).astype(np.int32)
    worst = np.where(pred[:, 0] != 0, pred[:, 0], pred[:, 1])[:, None]
    reason = np.where(worst != 0, worst, np.asarray(out.stages.reason))
    stage_ok = np.asarray(out.stages.success) & (worst == 0)
    # the predicted turn against the GT one, both as signed turns about the GT axis
    g_axis = np.asarray(gt.axis, np.float64)
    g_axis /= np.linalg.norm(g_axis, axis=1, keepdims=True)
    p_axis, p_ang = np.asarray(rot.axis, np.float64), np.asarray(rot.angle, np.float64)
    along = np.sign(np.sum(p_axis * g_axis, 1) + 1e-12)
    cos = np.clip(np.abs(np.sum(p_axis * g_axis, 1)), 0.0, 1.0)
    rel = np.asarray(rot.pivot, np.float64) - np.asarray(gt.pivot, np.float64)
    off = rel - np.sum(rel * g_axis, 1, keepdims=True) * g_axis
    return dict(success=stage_ok.all(1), stage_success=stage_ok, stage_reason=reason,
                joint_delta=np.asarray(out.stages.joint_delta), pred_reason=pred,
                axis_err_deg=np.degrees(np.arccos(cos)), angle_err=along * p_ang - angle,
                pivot_err=np.linalg.norm(off, axis=1), kf2_in_view=seen)


def gt_feasible(gt: dict) -> np.ndarray:
    """``bool [N]``: the trials whose task GT succeeds with key-frame 2 in view."""
    ok = np.asarray(gt["success"], bool)
    return ok & np.asarray(gt.get("kf2_in_view", np.ones(len(ok), bool)), bool)


def _evaluate(spec: str, policy: pol.Policy, *, task: str, group: Group, level: str, scene,
              sim, run, seed: int, search, frames) -> dict:
    """One policy's task results on one group (JSON-ready lists), keyed by its spec."""
    key = harness.policy_key(seed, group.index, spec, level)
    if task == "rotate":
        r = evaluate_rotate_group(group, policy, level, scene, sim, run, key, frames=frames)
    else:
        r = evaluate_task_group(group, policy, level, scene, sim, run, key, search=search,
                                frames=frames)
    return {k: np.asarray(v).tolist() for k, v in r.items()}


def run(groups: list[Group], policies: dict[str, pol.Policy], *, level: str, preset: str,
        out_dir: str | Path, assets_root=None, seed: int = 0, second: str = "search",
        second_candidates: int = SECOND_CANDIDATES, task: str = TASK,
        progress: bool = True) -> int:
    """Evaluates every (policy, group) that has no record yet; returns how many it ran.

    ``task``: ``pull_regrasp_push`` (``evaluate_task_group``) or ``rotate``
    (``evaluate_rotate_group``; groups whose target joint is not a hinge are skipped, and
    ``second`` does not apply: it is recorded as ``carried``).

    Each group's task GT (``gt_path``: the oracle's run, written once) gives every record
    its ``gt_success`` (module doc, "Which trials count"). Each group's scene, task program
    and policy-independent renders (key-frame 1; rotate's
    key-frame 2 too) are made once for all policies; records are JSON
    files (``record_path``) written atomically. ``second``: key-frame 2's GT prompt is the
    stage-1 GT grasp carried to the boundary state (``carried``) or, with ``search``, that
    grasp if it pushes the part back there, else the first of ``second_candidates`` surface
    samples that does (``task_gt.search_second``; the scene's target link needs mesh hulls,
    as converted objects have).

    Raises:
      ValueError: unknown ``task`` or ``second``, or ``search`` on a scene without mesh
        hulls.
    """
    from crayon_jax.sim import config, native, partnet

    if task not in EVAL_TASKS:
        raise ValueError(f"task={task!r}: use one of {', '.join(EVAL_TASKS)}")
    if second not in SECOND_MODES:
        raise ValueError(f"second={second!r}: use one of {', '.join(SECOND_MODES)}")
    if task == "rotate":
        second = "carried"
    mode = second_label(second, second_candidates)  # records are keyed by it
    out_dir = Path(out_dir)
    proto = config.get_preset(preset)
    done = 0
    for gi, g in enumerate(groups):
        todo = [s for s in policies
                if not record_path(out_dir, s, level, g.index, mode, task).is_file()]
        gt_file = gt_path(out_dir, level, g.index, mode, task)
        oracle_file = record_path(out_dir, GT_SPEC, level, g.index, mode, task)
        if not gt_file.is_file() and oracle_file.is_file():  # a folder from before task_gt/
            rec = json.loads(oracle_file.read_text())
            fileio.write_json(gt_file, {k: v for k, v in rec.items() if k not in _META})
        if not todo or g.n == 0:
            continue
        scene = harness.scene_of(g, assets_root)
        if task == "rotate" and scene.target_type != "hinge":
            continue  # a slide joint has no rotation axis
        task_run = native.make_native_task_rollout_fn(scene, proto, task)
        search, frames = None, None
        if task == "rotate":
            frames = rotate_frames(g, scene, proto.sim)
        else:
            frames = harness.render_group(scene, g)
        if second == "search":
            search = (native.make_native_rollout_fn(scene, proto),
                      partnet.link_surface_samples(scene, seed=seed), second_candidates)
        ctx = dict(task=task, group=g, level=level, scene=scene, sim=proto.sim, run=task_run,
                   seed=seed, search=search, frames=frames)
        if gt_file.is_file():
            gt = json.loads(gt_file.read_text())
        else:
            gt = _evaluate(GT_SPEC, pol.make_policy(GT_SPEC), **ctx)
            fileio.write_json(gt_file, gt)
        gt_ok = gt_feasible(gt)
        for spec in todo:
            # the oracle's run is the GT's (same answers, same key)
            r = gt if spec == GT_SPEC else _evaluate(spec, policies[spec], **ctx)
            rec = dict(policy=spec, level=level, preset=preset, task=task, second=mode,
                       group=g.index, object=g.object_id, category=g.category, joint=g.joint,
                       split=g.split, **r, gt_success=gt_ok.tolist(),
                       gt_joint_delta=gt["joint_delta"])
            fileio.write_json(record_path(out_dir, spec, level, g.index, mode, task), rec)
            done += 1
        if progress:
            print(f"[{gi + 1}/{len(groups)}] {g.object_id} {g.category} {g.joint}: "
                  f"{len(todo)} policies", flush=True)
    return done


def load_records(out_dir: str | Path) -> list[dict]:
    """Every task record under ``out_dir``; one written before its group's task GT, or before
    records kept the GT's stage motions, gets ``gt_success`` / ``gt_joint_delta`` from it
    (``gt_path``) where that exists."""
    out, gts = [], {}  # each group's GT read once, whatever the number of policies
    for p in sorted((Path(out_dir) / "task_records").glob("*/*/*/*/group_*.json")):
        r = json.loads(p.read_text())
        gt = gt_path(out_dir, r["level"], r["group"], r.get("second", "carried"),
                     r.get("task", TASK))
        if ("gt_success" not in r or "gt_joint_delta" not in r) and gt.is_file():
            if gt not in gts:
                g = json.loads(gt.read_text())
                gts[gt] = (gt_feasible(g).tolist(), g.get("joint_delta"))
            r.setdefault("gt_success", gts[gt][0])
            if gts[gt][1] is not None:
                r.setdefault("gt_joint_delta", gts[gt][1])
        out.append(r)
    return out


def summarize(records: list[dict], count: str = "feasible", margin: float = 0.0,
              min_delta: float | None = None) -> list[dict]:
    """Rows per (policy, level, split): trials, task success and each stage's, with Wilson
    95 % intervals, and the reasons of failed trials (first failed stage's).

    ``count``: ``feasible`` scores only trials whose task GT succeeds (``gt_success``;
    records without it count every trial), ``all`` every trial; key-frame 2 out of view is
    never counted. Rows report what they left out (``excluded_gt_failed``,
    ``excluded_kf2_out_of_view``). ``margin`` > 0 (with ``feasible``): only trials whose task
    GT succeeds *robustly* count, every stage moving the joint by >= ``(1 + margin) *
    min_delta`` (``task_gt.stages_clear``, as ``gt-tasks --margin``): a trial whose GT clears
    the threshold by a hair measures the threshold, not the policy.

    Raises:
      ValueError: unknown ``count``, a negative ``margin``, or ``margin`` without
        ``min_delta``.
    """
    if count not in TASK_COUNTS:
        raise ValueError(f"count={count!r}: use one of {', '.join(TASK_COUNTS)}")
    if margin < 0 or (margin > 0 and min_delta is None):
        raise ValueError(f"margin={margin}: use margin >= 0, with the preset's min_delta")
    rows: dict[tuple, dict] = {}
    for r in records:
        key = (r.get("task", TASK), r["policy"], r["level"], r["split"],
               r.get("second", "carried"))
        row = rows.setdefault(key, dict(task=key[0], policy=key[1], level=key[2],
                                        split=key[3], second=key[4], trials=0, success=0,
                                        stage1=0, stage2=0, reasons={}))
        succ = np.asarray(r["success"], bool)
        st = np.asarray(r["stage_success"], bool).reshape(len(succ), -1)
        reason = np.asarray(r["stage_reason"]).reshape(len(succ), -1)
        row["count"] = count
        keep = np.asarray(r.get("kf2_in_view", np.ones(len(succ), bool)), bool)
        feasible = np.ones(len(succ), bool)
        if count == "feasible" and "gt_success" in r:
            feasible = np.asarray(r["gt_success"], bool)
            if margin > 0:
                if "gt_joint_delta" not in r:
                    raise ValueError(f"margin={margin}: the record of group {r['group']} "
                                     f"({r['policy']}) holds no GT stage motions; rerun "
                                     "eval-tasks on a fresh --out")
                feasible = task_gt.stages_clear(feasible, r["gt_joint_delta"], min_delta,
                                                margin)
        row["margin"] = margin if count == "feasible" else 0.0
        row["excluded_gt_failed"] = row.get("excluded_gt_failed", 0) + int(
            (~feasible).sum())
        row["excluded_kf2_out_of_view"] = (row.get("excluded_kf2_out_of_view", 0)
                                           + int((feasible & ~keep).sum()))
        keep = keep & feasible
        succ, st, reason = succ[keep], st[keep], reason[keep]
        row["trials"] += len(succ)
        row["success"] += int(succ.sum())
        row["stage1"] += int(st[:, 0].sum())
        row["stage2"] += int(st[:, -1].sum()) if st.shape[1] > 1 else 0
        row["stages"] = st.shape[1]
        for i in np.nonzero(~succ)[0]:
            bad = np.nonzero(reason[i] != REASON_ID["ok"])[0]
            name = REASONS[int(reason[i, bad[0]] if len(bad) else reason[i, 0])]
            row["reasons"][name] = row["reasons"].get(name, 0) + 1
    out = []
    for row in rows.values():
        n = row["trials"]
        for f in ("success", "stage1", "stage2"):
            row[f + "_rate"] = row[f] / n if n and (f != "stage2" or row["stages"] > 1) \
                else None
            row[f + "_wilson95"] = list(wilson_interval(row[f], n))
        out.append(row)
    return sorted(out, key=lambda r: (r["task"], r["split"], r["policy"], r["level"],
                                      r["second"]))


def markdown(rows: list[dict]) -> str:
    """The summary as a markdown table."""
    lines = ["| task | split | policy | level | key-frame 2 GT | trials | task success [95 %] "
             "| stage 1 | stage 2 | failures |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lo, hi = r["success_wilson95"]
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(r["reasons"].items(),
                                                         key=lambda kv: -kv[1]))
        gt_left = ("whose task GT fails or clears a stage's threshold by less than "
                   f"{r['margin']:g} of it" if r.get("margin") else "whose task GT fails")
        left = [f"{r[k]} {what}" for k, what in (
            ("excluded_gt_failed", gt_left),
            ("excluded_kf2_out_of_view", "key-frame 2 out of view")) if r.get(k)]
        if left:
            reasons = " ".join(filter(None, [reasons, f"(not counted: {', '.join(left)})"]))
        st2 = "-" if r["stage2_rate"] is None else f"{r['stage2_rate']:.2f}"
        lines.append(f"| {r['task']} | {r['split']} | {r['policy']} | {r['level']} | "
                     f"{r['second']} | {r['trials']} | "
                     f"{r['success_rate']:.2f} [{lo:.2f}, {hi:.2f}] | {r['stage1_rate']:.2f} | "
                     f"{st2} | {reasons} |")
    return "\n".join(lines) + "\n"
