"""Closed-loop evaluation: render -> prompt -> policy -> lift -> rollout -> Outcome, per group.

For each stored scene group of a trial set (``eval/trialset.py``) the scene is built once, its
views are rendered once (nominal lights), the GT prompt is drawn at each level with its question
text (the same drawing and text as training), every policy answers, and all answers of the
group run in one fixed-size batched rollout per preset (MJX or native), so each structure
compiles once. Prediction-stage failures keep their reason code (``unparsed``, ``off_object``,
``no_depth``) and count as failures; no trial is dropped. Each (policy, level, group) is written
atomically to ``records/<policy>/<level>/group_*.npz``, so a killed sweep reruns only what is
missing.
"""

from __future__ import annotations

import dataclasses
import os
import re
import threading
import time
import zlib
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax import constants, geometry
from crayon_jax.data import generate
from crayon_jax.eval import policies as pol
from crayon_jax.eval.trialset import Group
from crayon_jax.padded import jit_padded, map_batches, pad_rows
from crayon_jax.prompts import draw, text
from crayon_jax.sim import config as sim_config
from crayon_jax.sim import plan as trial_plan
from crayon_jax.types import Camera, Pose, Trial, tree_index

RECORD_FIELDS = ("success_<preset>", "reason_<preset>", "joint_delta_<preset>", "pred_reason",
                 "pred_pose [N,4,3]", "gt_pose [N,4,3]", "pred_px [N,2]", "gt_px [N,2]",
                 "contact_err_px", "contact_err_mm", "z_err_deg", "y_err_deg", "m_err_deg")


def slug(spec: str) -> str:
    """A folder name for a policy spec (``vla:runs/x`` -> ``vla_runs_x``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", spec).strip("_")


def record_path(out_dir: Path, spec: str, level: str, index: int) -> Path:
    """Where the records of (policy, level, group) live."""
    return Path(out_dir) / "records" / slug(spec) / level / f"group_{index:05d}.npz"


def object_mask(seg: np.ndarray) -> np.ndarray:
    """Object pixels of a segmentation render (hand hidden): any body but the world (id 0)."""
    return seg > 0


GRIPPERS = ("finger", "suction")


def scene_of(group: Group, assets_root, gripper: str = "finger"):
    """The Scene of a stored group (its object, joint and scale) with the given gripper."""
    if gripper not in GRIPPERS:
        raise ValueError(f"unknown gripper {gripper!r}; expected one of {GRIPPERS}")
    job = generate.Job(group.index, group.source, group.object_id, group.category, group.joint,
                       group.split)
    return generate.job_scene(job, assets_root, group.scale, suction=gripper == "suction")


def render_group(scene, group: Group) -> dict:
    """Renders every view of a group (nominal lights): rgb, depth, object mask and target-part
    mask (host)."""
    from crayon_jax.sim.render import SceneRenderer

    r = SceneRenderer(scene)
    out = {"rgb": [], "depth": [], "mask": [], "part": []}
    try:
        for i in range(group.n):
            cam = Camera(K=np.asarray(group.trials.camera.K[i]),
                         world_from_cam=np.asarray(group.trials.camera.world_from_cam[i]))
            rgb, depth, seg = r.render_all(np.asarray(group.trials.object_qpos[i]), cam)
            out["rgb"].append(rgb)
            out["depth"].append(depth)
            out["mask"].append(object_mask(seg))
            out["part"].append(np.isin(seg, scene.target_bodies))
    finally:
        r.close()
    return {k: np.stack(v) for k, v in out.items()}


_prompt_from_pose = jit_padded(draw.prompt_from_pose)  # one compile per padded group size


def make_view(group: Group, renders: dict, level: str) -> pol.EvalView:
    """The policy's view of a group at a prompt level: GT crayons drawn, questions written."""
    t = group.trials
    cam = Camera(K=np.asarray(t.camera.K), world_from_cam=np.asarray(t.camera.world_from_cam))
    gt = jax.tree_util.tree_map(np.asarray, t.pose)
    prompt = _prompt_from_pose(gt, cam)
    images, questions = pol.draw_prompts(renders["rgb"], prompt, "d" if level == "-" else level,
                                         np.asarray(t.task_sign))
    return pol.EvalView(rgb=renders["rgb"], depth=renders["depth"], object_mask=renders["mask"],
                        part_mask=renders["part"], camera=cam, level=level,
                        image=images, question=questions,
                        task_sign=np.asarray(t.task_sign), gt=jax.tree_util.tree_map(
                            np.asarray, t.pose), prompt=prompt, group=int(group.index))


def levels_of(spec: str, levels: tuple[str, ...], policy_levels: dict | None = None
              ) -> tuple[str, ...]:
    """Prompt levels a policy runs at: ``-`` for prompt-free policies, else its own entry of
    ``policy_levels`` or the sweep's ``levels``."""
    if pol.is_level_free(spec):
        return ("-",)
    return tuple((policy_levels or {}).get(spec, levels))


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    c = np.sum(a * b, -1) / np.maximum(na * nb, 1e-12)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def _stack_pose(p: Pose) -> np.ndarray:
    return np.stack([np.asarray(getattr(p, f), np.float64)
                     for f in ("contact", "up", "forward", "move_dir")], 1)


_TRACE_LOCK = threading.Lock()


@dataclasses.dataclass
class Programs:
    """A group's scene and one batched rollout per preset, built (and, for MJX, compiled AOT
    for the fixed batch) before the group is evaluated: ``build_programs`` runs in worker
    threads ahead of the group loop, so XLA compiles of later scenes overlap the current one.

    Attributes:
      scene: the group's Scene; fns: preset -> ``rollout(trials [batch]) -> Outcome``;
      compile_s: wall time spent building and compiling (in its worker thread).
    """

    scene: object
    fns: dict
    compile_s: float


def build_programs(group: Group, presets: tuple[str, ...], backend: str, batch_size: int,
                   assets_root=None, gripper: str = "finger",
                   sim_threads: int | None = None) -> Programs:
    """Builds the group's scene (with the ``finger`` hand or the ``suction`` cup) and rollout
    functions (MJX: lowered and compiled for a batch of ``batch_size`` trials; native: the host
    rollout on ``sim_threads`` threads (None: all cores), its small JAX plan and scoring
    programs compiled at its first call: compiled here instead, in a ``run`` worker thread,
    they slowed a busy host's group loop, see BENCHMARKS.md)."""
    from crayon_jax.sim import native, rollout

    t0 = time.perf_counter()
    scene = scene_of(group, assets_root, gripper)
    fns = {}
    for preset in presets:
        proto = sim_config.get_preset(preset)
        if backend == "mjx":
            fn = rollout.make_rollout_fn(scene, proto)
            spec = jax.tree_util.tree_map(
                lambda x: jax.ShapeDtypeStruct((batch_size, *np.shape(x)[1:]), jnp.asarray(
                    x).dtype), pad_rows(group.trials, batch_size))  # shapes only
            with _TRACE_LOCK:  # tracing patches MJX's collision module-wide (mjx_patch)
                lowered = fn.jitted.lower(spec)
            compiled = lowered.compile()  # XLA compiles of several groups run in parallel

            def call(trials, compiled=compiled):
                trial_plan.validate_trials(scene, trials)
                return compiled(trials)

            fns[preset] = call
        else:
            fns[preset] = native.make_native_rollout_fn(scene, proto, threads=sim_threads)
    return Programs(scene=scene, fns=fns, compile_s=time.perf_counter() - t0)


def run_rollouts(programs: Programs, trials: Trial, batch_size: int) -> dict[str, object]:
    """Runs ``trials [N]`` under each preset in fixed batches; returns preset -> Outcome."""
    # padded on the host (repeats of the last trial, valid False): no per-size compile; the
    # batch goes to the device as jnp arrays (the dtypes the program was jitted for)
    return {preset: map_batches(lambda t, fn=fn: fn(jax.tree_util.tree_map(jnp.asarray, t)),
                                trials, batch_size)
            for preset, fn in programs.fns.items()}


def policy_key(seed: int, group_index: int, spec: str, level: str) -> jax.Array:
    """The PRNG key a policy answers a group with.

    Keyed by (group, spec, level), not by the position in a sweep's to-do list: a resumed
    sweep, or one with other policies beside, draws the same random answers.
    """
    key = jax.random.fold_in(jax.random.PRNGKey(seed), group_index)
    return jax.random.fold_in(key, zlib.crc32(f"{spec}|{level}".encode()) & 0x7FFFFFFF)


def first_repeats(pose: Pose, n: int) -> np.ndarray:
    """For each row of ``pose [k n]`` (k rows of a group's n trials, row ``r`` is trial
    ``r % n``), the first row with the same trial and a bit-identical pose (itself if none).

    Returns:
      ``[k n]`` int row indices, ``first[r] <= r``.
    """
    leaves = [np.ascontiguousarray(x).reshape(np.shape(x)[0], -1)
              for x in jax.tree_util.tree_leaves(pose)]
    rows = np.concatenate([x.view(np.uint8).reshape(len(x), -1) for x in leaves], 1)
    seen: dict = {}
    return np.array([seen.setdefault((r % n, rows[r].tobytes()), r) for r in range(len(rows))],
                    np.int64)


def safe_pose(ans: pol.Answer) -> Pose:
    """NaN answers become a finite dummy pose (the rollout parks non-finite poses anyway; the
    prediction-stage reason overrides the outcome)."""
    return jax.tree_util.tree_map(lambda x: np.nan_to_num(np.asarray(x, np.float32), nan=0.0),
                                  ans.pose)


def evaluate_group(group: Group, policies: dict[str, pol.Policy], levels: tuple[str, ...],
                   presets: tuple[str, ...], out_dir: Path, assets_root=None,
                   backend: str = "native", batch_size: int = 64, seed: int = 0,
                   backend_name: str | None = None, programs: Programs | None = None,
                   policy_levels: dict | None = None, gripper: str = "finger") -> dict:
    """Evaluates every (policy, level) of one group that has no record yet; writes records.

    ``begin_group`` then its returned ``finish``; the arguments and the result are theirs.
    """
    return begin_group(group, policies, levels, presets, out_dir, assets_root, backend,
                       batch_size, seed, backend_name, programs, policy_levels, gripper)()


def begin_group(group: Group, policies: dict[str, pol.Policy], levels: tuple[str, ...],
                presets: tuple[str, ...], out_dir: Path, assets_root=None,
                backend: str = "native", batch_size: int = 64, seed: int = 0,
                backend_name: str | None = None, programs: Programs | None = None,
                policy_levels: dict | None = None, gripper: str = "finger"
                ) -> Callable[[], dict]:
    """The first half of ``evaluate_group``: renders the group, starts the rows that read
    elsewhere (``read_ahead``: geometric's pool) and answers the others. The returned
    ``finish()`` answers the read-ahead rows, runs the rollouts, writes the records and
    returns the timings, so a caller may begin the next group in between (``run``).

    Args:
      group: the stored scene group; policies: spec -> Policy; levels: prompt levels;
      presets: scoring presets (each a rollout); out_dir: sweep folder; assets_root: converted
      objects; backend: ``mjx`` | ``native``; batch_size: rollout batch; seed: policy PRNG;
      programs: the group's prebuilt ``Programs`` (built here when None);
      policy_levels: spec -> levels for policies that run at fewer levels than ``levels``;
      gripper: ``finger`` | ``suction`` (the trials' end effector; the GT poses stay the
        trial set's finger poses).

    Returns:
      ``finish``, whose call returns the timings and counts: ``{"rendered": bool, "runs": k,
      "render_s", "policy_s", "sim_s", "compile_s", "policy_by_row", "cpu_render_s",
      "cpu_policy_s", "cpu_sim_s", "rollouts"}`` (rollouts: trial rows simulated, a row
      repeating an earlier row's trial and pose not again; compile_s: building the scene and
      programs, in whichever thread; policy_s and policy_by_row: this group's rows only,
      ``"spec@level"`` -> seconds, drawing the view included; ``cpu_*``: this process's CPU
      seconds, all its threads, over the render, policy and sim stages).
    """
    todo = []
    for spec in policies:
        for lv in levels_of(spec, levels, policy_levels):
            if not record_path(out_dir, spec, lv, group.index).is_file():
                todo.append((spec, lv))
    info = dict(rendered=False, runs=len(todo), render_s=0.0, policy_s=0.0, sim_s=0.0,
                compile_s=0.0, policy_by_row={}, cpu_render_s=0.0, cpu_policy_s=0.0,
                cpu_sim_s=0.0, rollouts=0)
    if not todo or group.n == 0:
        for spec, lv in todo:  # an empty group still gets (empty) records
            _write_records(out_dir, spec, lv, group, None, None, presets, backend_name or backend,
                           gripper=gripper)
        return lambda: info
    if programs is None:
        programs = build_programs(group, presets, backend, batch_size, assets_root, gripper)
    info["compile_s"] = programs.compile_s
    t0, c0 = time.perf_counter(), time.process_time()
    renders = render_group(programs.scene, group)
    info.update(rendered=True, render_s=time.perf_counter() - t0,
                cpu_render_s=time.process_time() - c0)
    views, ahead, by_row, answered = {}, {}, {}, {}

    def view(lv: str) -> pol.EvalView:  # drawn once per level, by the first row that needs it
        if lv not in views:
            views[lv] = make_view(group, renders, lv)
        return views[lv]

    t1, c1 = time.perf_counter(), time.process_time()
    for spec, lv in todo:  # rows that read elsewhere (geometric's pool) start now ...
        start = getattr(policies[spec], "read_ahead", None)
        if start is not None:
            ta = time.perf_counter()
            handle = start(view(lv))
            if handle is not None:
                ahead[spec, lv] = handle
            by_row[f"{spec}@{lv}"] = time.perf_counter() - ta
    # ... and are answered after the others, in finish (the answers do not depend on the
    # order: each row's key is its own, policy_key)

    def answer(rows):
        t_rows, c_rows = time.perf_counter(), time.process_time()
        for spec, lv in rows:
            ta = time.perf_counter()
            key = policy_key(seed, group.index, spec, lv)
            answered[spec, lv] = (policies[spec](view(lv), key, ahead[spec, lv])
                                  if (spec, lv) in ahead else policies[spec](view(lv), key))
            by_row[f"{spec}@{lv}"] = by_row.get(f"{spec}@{lv}", 0.0) + time.perf_counter() - ta
        info["policy_s"] += time.perf_counter() - t_rows
        info["cpu_policy_s"] += time.process_time() - c_rows

    info["policy_s"] = time.perf_counter() - t1  # starting the read-ahead rows
    info["cpu_policy_s"] = time.process_time() - c1
    answer([r for r in todo if r not in ahead])
    info["policy_by_row"] = by_row

    def finish() -> dict:
        answer([r for r in todo if r in ahead])
        answers = [answered[r] for r in todo]
        t = group.trials
        k = len(todo)
        rep = lambda x: np.concatenate([np.asarray(x)] * k)
        poses = [safe_pose(a) for a in answers]
        trials = Trial(object_qpos=rep(t.object_qpos),
                       pose=jax.tree_util.tree_map(lambda *xs: np.concatenate(xs), *poses),
                       task_sign=rep(t.task_sign),
                       camera=Camera(K=rep(t.camera.K),
                                     world_from_cam=rep(t.camera.world_from_cam)),
                       valid=np.ones(k * group.n, bool))
        # a row whose trial and pose repeat an earlier row's (e.g. best-of-N keeping the
        # greedy answer) is not simulated again: rows are independent, so it gets that
        # row's outcome, the one its own rollout would give
        first = first_repeats(trials.pose, group.n)
        trials = trials.replace(valid=first == np.arange(len(first)))
        t2, c2 = time.perf_counter(), time.process_time()
        outs = {p: jax.tree_util.tree_map(lambda x: np.asarray(x)[first], o)
                for p, o in run_rollouts(programs, trials, batch_size).items()}
        info.update(sim_s=time.perf_counter() - t2, cpu_sim_s=time.process_time() - c2,
                    rollouts=int(trials.valid.sum()))
        n = group.n
        for j, (spec, lv) in enumerate(todo):
            sl = slice(j * n, (j + 1) * n)
            part = {p: jax.tree_util.tree_map(lambda x, sl=sl: x[sl], o)
                    for p, o in outs.items()}
            _write_records(out_dir, spec, lv, group, answers[j], part, presets,
                           backend_name or backend, views.get(lv), gripper)
        return info

    return finish


def _write_records(out_dir, spec, lv, group: Group, ans, outs, presets, backend, view=None,
                   gripper: str = "finger"):
    n = group.n if ans is not None else 0
    rec = dict(n=np.array(n), object_id=np.array(group.object_id), category=np.array(
        group.category), split=np.array(group.split), joint=np.array(group.joint),
        policy=np.array(spec), level=np.array(lv), backend=np.array(backend),
        gripper=np.array(gripper), view=np.asarray(group.view)[:n].astype(np.int16),
        presets=np.array(list(presets)))
    if ans is None:
        for p in presets:
            rec[f"success_{p}"] = np.zeros(0, bool)
            rec[f"reason_{p}"] = np.zeros(0, np.int8)
            rec[f"joint_delta_{p}"] = np.zeros(0, np.float32)
        for f in ("pred_reason", "contact_err_px", "contact_err_mm", "z_err_deg", "y_err_deg",
                  "m_err_deg"):
            rec[f] = np.zeros(0, np.float32)
        rec.update(pred_pose=np.zeros((0, 4, 3), np.float32), gt_pose=np.zeros((0, 4, 3),
                   np.float32), pred_px=np.zeros((0, 2), np.float32),
                   gt_px=np.zeros((0, 2), np.float32))
    else:
        bad = ans.reason != 0
        for p in presets:
            o = outs[p]
            rec[f"success_{p}"] = np.asarray(o.success, bool) & ~bad
            rec[f"reason_{p}"] = np.where(bad, ans.reason, np.asarray(o.reason)).astype(np.int8)
            rec[f"joint_delta_{p}"] = np.asarray(o.joint_delta, np.float32)
        gt = _stack_pose(group.trials.pose)
        pred = _stack_pose(ans.pose)
        gt_px = np.asarray(view.prompt.contact_px, np.float64) if view is not None else (
            np.full((n, 2), np.nan))
        rec.update(pred_reason=ans.reason.astype(np.int8), pred_pose=pred.astype(np.float32),
                   gt_pose=gt.astype(np.float32), pred_px=ans.contact_px.astype(np.float32),
                   gt_px=gt_px.astype(np.float32),
                   contact_err_px=np.linalg.norm(ans.contact_px - gt_px, axis=-1).astype(
                       np.float32),
                   contact_err_mm=(1e3 * np.linalg.norm(pred[:, 0] - gt[:, 0], axis=-1)).astype(
                       np.float32),
                   z_err_deg=_angle_deg(pred[:, 1], gt[:, 1]).astype(np.float32),
                   y_err_deg=_angle_deg(pred[:, 2], gt[:, 2]).astype(np.float32),
                   m_err_deg=_angle_deg(pred[:, 3], gt[:, 3]).astype(np.float32))
    path = record_path(out_dir, spec, lv, group.index)
    path.parent.mkdir(parents=True, exist_ok=True)
    generate.write_atomic(path, rec)


@dataclasses.dataclass(frozen=True)
class SweepStats:
    """Totals of one ``run`` call (this process only).

    Attributes:
      groups: groups given; groups_run: groups that had work; trials_run: trial outcomes
      produced (policies x levels x views x presets); wall_s: wall time of the call;
      render_s, policy_s, sim_s: main-thread time rendering, answering, simulating;
      compile_s: scene + program build time summed over groups (worker threads, overlapping);
      wait_s: main-thread time spent waiting for a group's programs.
    """

    groups: int
    groups_run: int
    trials_run: int
    wall_s: float
    render_s: float
    policy_s: float
    sim_s: float
    compile_s: float
    wait_s: float


def _needs_work(g: Group, policies, levels, out_dir, policy_levels=None) -> bool:
    return any(not record_path(out_dir, spec, lv, g.index).is_file()
               for spec in policies
               for lv in levels_of(spec, levels, policy_levels))


def claim_files(folder: str | Path) -> Callable[[Group], bool]:
    """Groups shared by the processes of one sweep through files: ``claim(group)`` is True for
    the one process that first creates ``folder/group_<index>`` (``O_EXCL``: atomic on a local
    file system), False for every other. Use a fresh folder per launch: a resumed sweep
    skips finished groups by their records, and re-claims the rest.

    Raises:
      OSError: the folder cannot be made.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)

    def claim(group: Group) -> bool:
        try:
            fd = os.open(folder / f"group_{group.index}", os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:
            return False
        os.write(fd, f"{os.getpid()}\n".encode())
        os.close(fd)
        return True

    return claim


def largest_first(groups: list[Group]) -> list[Group]:
    """The groups by trial count, largest first (stable): processes that share a queue of
    groups (``claim_files``) then end close together, the small groups filling the tail."""
    return sorted(groups, key=lambda g: -g.n)


def run(groups: list[Group], policies: dict[str, pol.Policy], *, levels: tuple[str, ...],
        presets: tuple[str, ...], out_dir: str | Path, assets_root=None, backend: str = "native",
        batch_size: int = 64, seed: int = 0, progress: bool = True,
        backend_name: str | None = None, compile_workers: int = 0,
        policy_levels: dict | None = None, gripper: str = "finger",
        claim: Callable[[Group], bool] | None = None, pipeline: bool = True,
        sim_threads: int | None = None) -> SweepStats:
    """Evaluates policies on every group (resumable; see module doc).

    Args:
      groups: the trial set's groups; policies: spec -> Policy; levels: prompt levels;
      presets: scoring presets; out_dir: sweep folder; assets_root: converted objects;
      backend: ``mjx`` | ``native``; batch_size: rollout batch; seed: policy PRNG seed;
      progress: a bar; backend_name: what records say ran the trials (default ``backend``);
      compile_workers: threads building the next groups' scenes and (MJX) compiling their
        rollouts ahead of the group loop (0: in the loop, one group at a time);
      policy_levels: spec -> levels for policies that run at fewer levels than ``levels``;
      gripper: ``finger`` | ``suction`` (one per sweep folder: the CLI keeps them apart).
      claim: None (every group with work is this call's), or ``group -> bool`` (e.g.
        ``claim_files``): the groups are a queue shared with other processes, and this call
        evaluates only those it claims, in order, each claimed once when it is next (or is
        queued for a compile-ahead build: then at most ``compile_workers`` ahead).
      pipeline: begin each group (``begin_group``) before finishing the one before, so that
        rows reading elsewhere (geometric's pool) read while this process renders and answers
        the next group; the records are the same (a group that fails or is interrupted while
        beginning first lets the one before finish).
      sim_threads: native rollout threads (None: all the host's cores; several processes on
        one host may each take fewer).
    """
    import concurrent.futures

    from tqdm import tqdm

    out_dir = Path(out_dir)
    t0 = time.perf_counter()
    tot = dict(render_s=0.0, policy_s=0.0, sim_s=0.0, compile_s=0.0)
    wait_s = 0.0
    run_groups = trials = 0
    work = [g for g in groups if g.n and _needs_work(g, policies, levels, out_dir, policy_levels)]
    idle = [g for g in groups if g not in work]
    for g in idle:  # empty groups still get (empty) records; finished ones are skipped
        evaluate_group(g, policies, levels, presets, out_dir, assets_root, backend, batch_size,
                       seed, backend_name, policy_levels=policy_levels, gripper=gripper)
    bar = tqdm(total=len(work), desc=f"eval ({backend})", unit="scene", disable=not progress)
    pool = (concurrent.futures.ThreadPoolExecutor(compile_workers) if compile_workers
            else None)
    claimed: dict[int, bool] = {}

    def mine(g: Group) -> bool:  # claimed once, by this call or another process
        if g.index not in claimed:
            claimed[g.index] = claim is None or claim(g)
        return claimed[g.index]

    window = compile_workers if claim is not None else 2 * compile_workers

    def done(g: Group, finish: Callable[[], dict], waited: float) -> None:
        nonlocal run_groups, trials
        info = finish()
        run_groups += 1
        trials += info["runs"] * g.n * len(presets)
        for k in tot:
            tot[k] += info[k]
        log_timing(out_dir, dict(
            event="group", group=g.index, object_id=g.object_id, split=g.split, n=g.n,
            runs=info["runs"], outcomes=info["runs"] * g.n * len(presets), wait_s=waited,
            **{k: info[k] for k in tot}, policy_by_row=info["policy_by_row"],
            rollouts=info["rollouts"], **{k: info[k] for k in CPU_STAGES}))
        bar.update(1)
        bar.set_postfix(trials=trials)

    pending = None  # (group, finish, programs wait) begun and not finished
    try:
        ahead = {}
        build = lambda g: build_programs(g, presets, backend, batch_size, assets_root, gripper,
                                         sim_threads)
        for i, g in enumerate(work):
            wait_before = wait_s
            if pool is not None:
                queued = 0
                for h in work[i:]:  # keep a window of builds queued (of this call's groups)
                    if queued >= window:
                        break
                    if h.index not in ahead:
                        if not mine(h):
                            continue
                        ahead[h.index] = pool.submit(build, h)
                    queued += 1
            if not mine(g):
                bar.update(1)
                continue
            try:
                if pool is not None:
                    tw = time.perf_counter()
                    programs = ahead.pop(g.index).result()
                    wait_s += time.perf_counter() - tw
                else:
                    programs = build(g)
                begun = (g, begin_group(g, policies, levels, presets, out_dir, assets_root,
                                        backend, batch_size, seed, backend_name, programs,
                                        policy_levels, gripper), wait_s - wait_before)
            except BaseException:  # (a kill too) the group begun before is answered: keep it
                if pending is not None:
                    done(*pending)
                raise
            if pending is not None:
                done(*pending)
            pending = begun
            if not pipeline:
                done(*pending)
                pending = None
        if pending is not None:
            done(*pending)
    finally:
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        bar.close()
    return SweepStats(groups=len(groups), groups_run=run_groups, trials_run=trials,
                      wall_s=time.perf_counter() - t0, wait_s=wait_s, **tot)


TIMINGS = "timings.jsonl"  # per-group timing lines of a sweep folder (all calls, all shards)
CPU_STAGES = ("cpu_render_s", "cpu_policy_s", "cpu_sim_s")  # a group line's stage CPU seconds


def cpu_seconds() -> tuple[float, float]:
    """(this process's CPU seconds, all threads, user + system; the same of its live child
    processes, e.g. geometric's reader pool, read from ``/proc``: 0 where that is missing),
    both counted from each process's start."""
    import multiprocessing

    t = os.times()
    children = 0.0
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    for c in multiprocessing.active_children():
        try:
            with open(f"/proc/{c.pid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
            children += (int(fields[11]) + int(fields[12])) / tick  # utime, stime
        except (OSError, IndexError, ValueError):
            continue
    return t.user + t.system, children


def log_timing(out_dir: str | Path, line: dict) -> None:
    """Appends one JSON line (plus ``t``: wall clock, ``pid``, ``cpu_self_s`` and
    ``cpu_children_s``: ``cpu_seconds()`` so far) to the sweep's ``timings.jsonl``.

    ``event="start"`` marks a process's start (``crayon-jax eval`` writes it before loading its
    policies), ``event="group"`` one finished scene group (``run``). One short ``write`` in
    append mode per line, so shard processes sharing a folder do not interleave lines.
    """
    import json

    path = Path(out_dir) / TIMINGS
    path.parent.mkdir(parents=True, exist_ok=True)
    own, children = cpu_seconds()
    with open(path, "a") as f:
        f.write(json.dumps({**line, "t": time.time(), "pid": os.getpid(), "cpu_self_s": own,
                            "cpu_children_s": children}) + "\n")


def timing_summary(lines: list[dict]) -> dict:
    """End-to-end rate of a sweep folder from its timing lines, over every call and shard.

    A process is active from its ``start`` line to its last ``group`` line; the sweep's wall
    time is the length of the union of those intervals (calls one after another add up,
    shards running at once overlap), so idle time between calls does not count. A process's
    start-up (model loading, the first compiles) is its first group's end minus its start.
    The rate with start-ups left out (``warm_*``) counts the groups after each process's
    first, over the union of the intervals from each first group's end to its last group's.

    Args:
      lines: parsed ``timings.jsonl`` lines (``event``, ``t``, ``pid``; group lines also
        ``outcomes``, ``render_s``, ``policy_s``, ``sim_s``, ``compile_s``, ``wait_s`` and
        ``policy_by_row``).

    Returns:
      ``{"processes", "groups", "outcomes", "wall_s", "trials_per_s", "startup_s"`` (summed
      over processes)``, "warm_outcomes", "warm_wall_s", "warm_trials_per_s", "render_s",
      "policy_s", "sim_s", "compile_s", "wait_s", "policy_by_row", "cpu_render_s",
      "cpu_policy_s", "cpu_sim_s", "cpu_self_s", "cpu_children_s"}`` (seconds summed over
      groups; compile_s in worker threads; a rate is None where its wall is 0; ``cpu_*_s``
      CPU seconds: the stages' in the processes' own threads, summed over groups, and each
      process's own and its live children's from its start line to its last line, summed;
      0 for lines written without them).
    """
    spans: dict = {}  # (pid, start t) -> [start t, first group t or None, last t]
    current: dict = {}  # pid -> key of its latest start
    cpu: dict = {}  # key -> [(self, children) at its start, the same at its last line]
    keys = ("render_s", "policy_s", "sim_s", "compile_s", "wait_s")
    tot = dict.fromkeys(keys + CPU_STAGES, 0.0)
    at = lambda ln: (ln.get("cpu_self_s", 0.0), ln.get("cpu_children_s", 0.0))
    by_row: dict = {}
    groups = outcomes = warm_outcomes = 0
    for ln in sorted(lines, key=lambda x: x["t"]):
        if ln["event"] == "start":
            current[ln["pid"]] = (ln["pid"], ln["t"])
            spans[current[ln["pid"]]] = [ln["t"], None, ln["t"]]
            cpu[current[ln["pid"]]] = [at(ln), at(ln)]
            continue
        if ln["event"] != "group":
            continue
        key = current.get(ln["pid"])
        if key is None:  # no start line (a harness.run called from code): from this group
            key = current[ln["pid"]] = (ln["pid"], ln["t"])
            spans[key] = [ln["t"], ln["t"], ln["t"]]
            cpu[key] = [at(ln), at(ln)]
        sp = spans[key]
        cpu[key][1] = at(ln)
        if sp[1] is None:
            sp[1] = ln["t"]
        else:  # a group after the process's first: its start-up is behind it
            warm_outcomes += ln["outcomes"]
        sp[2] = ln["t"]
        groups += 1
        outcomes += ln["outcomes"]
        for k in keys:
            tot[k] += ln[k]
        for k in CPU_STAGES:
            tot[k] += ln.get(k, 0.0)
        for row, v in ln.get("policy_by_row", {}).items():
            by_row[row] = by_row.get(row, 0.0) + v
    def union(intervals):  # total length of the union of [a, b] intervals
        total, end = 0.0, -float("inf")
        for a, b in sorted(intervals):
            if b > end:
                total += b - max(a, end)
                end = b
        return total

    wall = union((a, b) for a, _, b in spans.values())
    warm = union((f, b) for _, f, b in spans.values() if f is not None)
    return dict(processes=len(spans), groups=groups, outcomes=outcomes, wall_s=wall,
                trials_per_s=outcomes / wall if wall > 0 else None,
                startup_s=sum(f - a for a, f, _ in spans.values() if f is not None),
                warm_outcomes=warm_outcomes, warm_wall_s=warm,
                warm_trials_per_s=warm_outcomes / warm if warm > 0 else None,
                cpu_self_s=sum(b[0] - a[0] for a, b in cpu.values()),
                cpu_children_s=sum(b[1] - a[1] for a, b in cpu.values()),
                **tot, policy_by_row=by_row)


def read_timings(out_dir: str | Path) -> list[dict]:
    """The parsed lines of a sweep folder's ``timings.jsonl`` ([] when there is none; a line
    cut short by a kill is skipped)."""
    import json

    path = Path(out_dir) / TIMINGS
    if not path.is_file():
        return []
    out = []
    for x in path.read_text().splitlines():
        try:
            out.append(json.loads(x))
        except json.JSONDecodeError:  # a line cut by a kill mid-write
            continue
    return out


def unseen_first(groups: list[Group]) -> list[Group]:
    """The groups with the unseen split's first, each split in its given order (a sweep cut
    short then has both Table-1 columns; records do not depend on the order)."""
    return sorted(groups, key=lambda g: g.split != "test_unseen")


def load_records(out_dir: str | Path) -> list[dict]:
    """Every record file of a sweep folder, as dicts of arrays plus ``group`` (the trial-set
    group index of the file)."""
    recs = []
    for p in sorted(Path(out_dir).glob("records/*/*/group_*.npz")):
        with np.load(p) as f:
            recs.append({k: f[k] for k in f.files} | {"group": int(p.stem.split("_")[1])})
    return recs


def complete_records(records: list[dict]) -> tuple[list[dict], list[int]]:
    """The records of the groups that every (policy, level) row of a sweep finished.

    A sweep cut short (a device's time limit, a kill) leaves some rows with groups the others
    lack; a table over all records would compare rows on different trials. This keeps the
    groups present for every row, so every row is over the same trials.

    Args:
      records: ``load_records`` output (each with its ``group`` index).

    Returns:
      (kept records, sorted indices of the groups dropped).
    """
    rows: dict[tuple[str, str], set] = {}
    for r in records:
        rows.setdefault((str(r["policy"]), str(r["level"])), set()).add(int(r["group"]))
    every = set.intersection(*rows.values()) if rows else set()
    dropped = sorted(set.union(*rows.values()) - every) if rows else []
    return [r for r in records if int(r["group"]) in every], dropped


def reason_names(codes: np.ndarray) -> list[str]:
    """Reason names of integer codes."""
    return [constants.REASONS[int(c)] for c in codes]



def sample_grid(groups: list[Group], out_dir: str | Path, path: str | Path, assets_root=None,
                max_groups: int = 4, views: int = 2) -> int:
    """An image grid of sample trials: for a few groups, each policy's answer drawn on the
    prompted image with its outcome (``report.draw_answer``); one row per (group, view).

    Args:
      groups: the trial set's groups; out_dir: the sweep folder (records); path: PNG to write;
      assets_root: converted objects; max_groups: groups sampled (spread over the list);
      views: views per group.

    Returns:
      the number of tiles drawn.
    """
    from crayon_jax.eval import report

    recs = {}
    for r in load_records(out_dir):
        recs.setdefault(str(r["object_id"]) + "/" + str(r["joint"]), []).append(r)
    have = [g for g in groups if g.n and f"{g.object_id}/{g.joint}" in recs]
    pick = [have[i] for i in np.linspace(0, len(have) - 1, min(max_groups, len(have))).astype(int)
            ] if have else []
    tiles = []
    cols = 1
    for g in pick:
        rs = sorted(recs[f"{g.object_id}/{g.joint}"], key=lambda r: (str(r["policy"]),
                                                                     str(r["level"])))
        rs = [r for r in rs if len(r["pred_px"])]
        cols = max(cols, len(rs))
        scene = scene_of(g, assets_root)
        renders = render_group(scene, g)
        cache = {}
        for v in range(min(views, g.n)):
            for r in rs:
                lv = str(r["level"])
                if lv not in cache:
                    cache[lv] = make_view(g, renders, lv)
                view = cache[lv]
                preset = str(r["presets"][0])
                ok = bool(r[f"success_{preset}"][v])
                z = r["pred_pose"][v, 1]
                cam = tree_index(view.camera, v)
                tip = np.asarray(geometry.project(jnp.asarray(
                    r["pred_pose"][v, 0] - 0.13 * z), cam)[0], np.float64) if np.all(
                    np.isfinite(z)) else np.full(2, np.nan)
                reason = constants.REASONS[int(r[f"reason_{preset}"][v])]
                label = f"{r['policy']} {lv} {reason}"
                tiles.append(report.draw_answer(view.image[v], r["pred_px"][v], tip, ok, label))
    report.save_grid(tiles, Path(path), cols=cols)
    return len(tiles)


def trial_frames(group: Group, index: int, pose: Pose, preset: str, assets_root=None,
                 every: int = 23, crop: int = 224, gripper: str = "finger") -> np.ndarray:
    """A frame strip of one trial replayed on native MuJoCo with the hand shown.

    Args:
      group: the trial's group; index: trial (view) within it; pose: the pose to execute
      (world, unbatched); preset: protocol preset; assets_root: converted objects; every:
      steps between frames; crop: centre crop of each frame (px); gripper: ``finger`` |
      ``suction``.

    Returns:
      ``[crop, n_frames * crop, 3]`` uint8, left to right in time.
    """
    import mujoco

    from crayon_jax.sim.render import SceneRenderer

    scene = scene_of(group, assets_root, gripper)
    proto = sim_config.get_preset(preset)
    t = tree_index(group.trials, index)
    trial = Trial(object_qpos=jnp.asarray(t.object_qpos), pose=jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, jnp.float32), pose), task_sign=jnp.asarray(t.task_sign),
        camera=Camera(K=jnp.asarray(t.camera.K), world_from_cam=jnp.asarray(
            t.camera.world_from_cam)), valid=jnp.asarray(True))
    plan = trial_plan.make_plan(scene, proto.sim, trial)
    ctrl = np.asarray(trial_plan.control_sequence(scene, proto.sim, plan), np.float64)
    m = scene.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(trial_plan.initial_qpos(scene, plan))
    mujoco.mj_forward(m, d)
    cam = Camera(K=np.asarray(t.camera.K), world_from_cam=np.asarray(t.camera.world_from_cam))
    r = SceneRenderer(scene)
    frames = []
    h = r.renderer.height
    r0 = (h - crop) // 2
    try:
        for step in range(proto.sim.total_steps + 1):
            if step % every == 0 or step == proto.sim.total_steps:
                rgb, _ = r.render(d.qpos.copy(), cam, hide_hand=False)
                frames.append(rgb[r0:r0 + crop, r0:r0 + crop])
            if step < proto.sim.total_steps:
                d.ctrl[:] = ctrl[step]
                mujoco.mj_step(m, d)
    finally:
        r.close()
    return np.concatenate(frames, 1)


def score_candidates(groups: list[Group], out_dir: str | Path, scorer, *, level: str = "d",
                     preset: str = "strict_clear", assets_root=None) -> list[dict]:
    """The policy as a scorer: a VLA's log-likelihood of every simulated answer of a sweep.

    For each trial, the poses that the sweep's policies answered (``records/``; unliftable
    answers skipped) are written as answer texts for the trial's camera (as training writes
    them), and ``scorer(obs [B], answers [B, K, N]) -> [B, K]`` scores them on the trial's
    observation at ``level``. Each scored candidate keeps its simulated outcome, so how well
    the score ranks success can be measured (``report.auc_rows``).

    Args:
      groups: the trial set's groups; out_dir: the sweep folder; scorer: e.g.
      ``policies.make_vla_scorer(model)``; level: prompt level of the scored observation;
      preset: whose outcomes; assets_root: converted objects.

    Returns:
      one dict per scored candidate: ``category, split, object_id, policy, level, view,
      loglik, success``.
    """
    from crayon_jax.model.tokenizer import TokenizeError, get_tokenizer

    tok = get_tokenizer()
    by_key: dict[str, list[dict]] = {}
    for r in load_records(out_dir):
        if f"success_{preset}" in r and len(r["pred_pose"]):
            by_key.setdefault(f"{r['object_id']}/{r['joint']}", []).append(r)
    rows = []
    for g in groups:
        recs = by_key.get(f"{g.object_id}/{g.joint}", [])
        if not recs or not g.n:
            continue
        view = make_view(g, render_group(scene_of(g, assets_root), g), level)
        cands: list[list[tuple]] = [[] for _ in range(g.n)]
        for r in recs:
            for v in range(min(g.n, len(r["pred_pose"]))):
                p = r["pred_pose"][v]
                if not np.all(np.isfinite(p)):
                    continue
                cam = tree_index(view.camera, v)
                pose = Pose(contact=jnp.asarray(p[0]), up=jnp.asarray(p[1]),
                            forward=jnp.asarray(p[2]), move_dir=jnp.asarray(p[3]))
                pr = jax.tree_util.tree_map(np.asarray, draw.prompt_from_pose(pose, cam))
                try:
                    ids = tok.answer_ids(text.answer_for(pr, pose, cam))
                except (TokenizeError, ValueError):
                    continue  # a pixel outside the image cannot be written as an answer
                cands[v].append((ids, str(r["policy"]), str(r["level"]),
                                 bool(r[f"success_{preset}"][v])))
        k = max(len(c) for c in cands)
        if not k:
            continue
        ans = np.zeros((g.n, k, tok.grammar.length), np.int32)
        for v, c in enumerate(cands):
            for j in range(k):
                ans[v, j] = c[min(j, len(c) - 1)][0] if c else ans[v, j]
        scores = scorer(view, ans)
        for v, c in enumerate(cands):
            for j, (_, spec, lv, ok) in enumerate(c):
                rows.append(dict(category=g.category, split=g.split, object_id=g.object_id,
                                 policy=spec, level=lv, view=v, loglik=float(scores[v, j]),
                                 success=ok))
    return rows
