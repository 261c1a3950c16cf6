"""Dataset generation: scenes -> renders -> GT candidates -> batched trials -> sample shards.

One *job* is one scene (object, target joint, scale): ``views_per_job`` views, each with its own
settled object state, camera and task; ``candidates_per_view`` GT candidates per view, all
validated in one batched trial call (MJX on an accelerator, native MuJoCo otherwise); at most
``keep_per_view`` successes per view become samples. Job ``i`` is a pure function of
``(config, i)``, its shard ``shard_{i:05d}.npz`` is written atomically (temp file + rename)
and finished shards are skipped on restart, so an interrupted run loses or duplicates nothing.
Every attempt is kept in its shard's log with a reason code (view-level:
``candidates.VIEW_REASONS``; trial-level: ``constants.REASONS``).
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import os
import time
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax import constants, fileio, geometry
from crayon_jax.data import candidates, splits
from crayon_jax.data.config import DataConfig
from crayon_jax.data.shards import LOG_FIELDS, MAX_OBJ_Q, SCHEMA, SCHEMA_VERSION  # noqa: F401
from crayon_jax.prompts import draw, templates, text
from crayon_jax.sim import config as sim_config
from crayon_jax.sim import fixtures, native, partnet, rollout, samplers
from crayon_jax.sim.render import SceneRenderer
from crayon_jax.sim.scene import Scene
from crayon_jax.types import Camera, Outcome, Pose, Trial


@dataclasses.dataclass(frozen=True)
class Job:
    """One scene job (static description; the randomness comes from ``(seed, index)``)."""

    index: int
    source: str
    object_id: str
    category: str
    joint: str
    split: str
    round: int = 0


def plan_jobs(cfg: DataConfig, assets_root: str | Path | None = None) -> list[Job]:
    """All jobs of a config, in order (round-major, so an early stop covers every object).

    Raises:
      ValueError: partnet source without assets, or no object of the requested split.
    """
    scenes: list[tuple[str, str, str, str]] = []
    if cfg.source == "fixtures":
        for name in cfg.objects:
            fx = fixtures.make_fixture(name)
            scenes += [(name, fx.category, j, cfg.split) for j in sorted(fx.reach)]
    elif cfg.source == "partnet":
        if assets_root is None or not Path(assets_root).is_dir():
            raise ValueError(f"data config {cfg.name!r} reads converted objects: pass an existing "
                             f"assets root (got {assets_root!r}; run crayon-convert first)")
        ids = list(cfg.objects) or partnet.list_assets(assets_root)
        table = splits.load_splits()
        for oid in ids:
            try:
                asset = partnet.load_asset(assets_root, oid)
            except (FileNotFoundError, ValueError) as e:
                print(f"skipping object {oid}: {e}")
                continue
            sp = splits.split_of(oid, asset.category, table)
            if not cfg.objects and sp != cfg.split:
                continue
            scenes += [(oid, asset.category, j["name"], sp) for j in asset.joints]
        if not scenes:
            raise ValueError(f"no converted object of split {cfg.split!r} under {assets_root}")
    else:
        raise ValueError(f"unknown data source {cfg.source!r}; use 'fixtures' or 'partnet'")
    jobs = []
    for r in range(cfg.rounds):
        for oid, cat, joint, sp in scenes:
            jobs.append(Job(len(jobs), cfg.source, oid, cat, joint, sp, r))
    return jobs


def job_scene(job: Job, assets_root, scale: float, suction: bool = False) -> Scene:
    """The scene of a job's (object, joint) at object scale ``scale`` (finger hand, or the
    suction cup with ``suction``)."""
    if job.source == "fixtures":
        return fixtures.make_fixture(job.object_id).make_scene(job.joint, scale=scale,
                                                               suction=suction)
    return partnet.object_scene(partnet.load_asset(assets_root, job.object_id), job.joint,
                                scale=scale, suction=suction)


@dataclasses.dataclass
class Prepared:
    """A job after rendering and candidate sampling (host arrays), before validation."""

    job: Job
    scene: Scene
    trials: Trial | None  # [V * C], None when no view gave candidates
    views: dict
    view_reason: np.ndarray
    cand_view: np.ndarray
    cand_pixel: np.ndarray
    prep_s: float


def prepare_job(job: Job, cfg: DataConfig, assets_root=None, threads: int | None = None
                ) -> Prepared:
    """Builds the job's scene, settles V object states, renders V views and samples candidates.

    Deterministic in ``(cfg.seed, job.index)``; ``threads`` only sets the settle rollout's
    thread count (default: all cores).
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng([cfg.seed, job.index])
    key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), job.index)
    scale = float(rng.uniform(*cfg.scale_range))
    scene = job_scene(job, assets_root, scale)
    V, C = cfg.views_per_job, cfg.candidates_per_view
    signs = np.array([constants.TASK_SIGN[t] for t in rng.choice(cfg.tasks, V)], np.float32)
    kq, kc = jax.random.split(key)
    q = np.asarray(jax.vmap(lambda k, s: samplers.sample_object_qpos(k, scene, s))(
        jax.random.split(kq, V), jnp.asarray(signs)))
    q, settled = native.settle_object_qpos(scene, q, steps=cfg.settle_steps, threads=threads)
    cams = jax.vmap(lambda k: geometry.sample_camera(k, scene.scale))(jax.random.split(kc, V))
    K_all, W_all = np.asarray(cams.K, np.float64), np.asarray(cams.world_from_cam, np.float64)
    renderer = SceneRenderer(scene)
    views = {k: [] for k in ("rgb", "depth", "seg", "mask")}
    view_reason = np.zeros(V, np.int8)
    cand = []
    try:
        for v in range(V):
            cam_v = Camera(K=K_all[v], world_from_cam=W_all[v])
            rgb, depth, seg = renderer.render_all(q[v], cam_v, rng=rng)
            views["rgb"].append(rgb)
            views["depth"].append(depth)
            views["seg"].append(seg.astype(np.int16))
            views["mask"].append(np.isin(seg, scene.target_bodies))
            if not settled[v]:
                view_reason[v] = candidates.VIEW_REASON_ID["not_settled"]
                continue
            reason, cd = candidates.view_candidates(rng, scene, q[v], depth, seg, K_all[v],
                                                    W_all[v], C, float(signs[v]),
                                                    cfg.approach_noise)
            view_reason[v] = candidates.VIEW_REASON_ID[reason]
            if cd is not None:
                cand.append((v, cd))
    finally:
        renderer.close()
    if not cand:
        return Prepared(job, scene, None, views, view_reason, np.zeros(0, np.int16),
                        np.zeros((0, 2), np.int32), time.perf_counter() - t0)
    cv = np.concatenate([np.full(C, v, np.int16) for v, _ in cand])
    cat = lambda f: np.concatenate([getattr(cd, f) for _, cd in cand]).astype(np.float32)
    n_real = len(cv)
    pad = V * C - n_real  # fixed batch per config: one compiled shape
    idx = np.concatenate([np.arange(n_real), np.full(pad, n_real - 1)]).astype(int)
    cvi = cv[idx]
    trials = Trial(
        object_qpos=jnp.asarray(q[cvi], jnp.float32),
        pose=Pose(contact=jnp.asarray(cat("contact")[idx]), up=jnp.asarray(cat("up")[idx]),
                  forward=jnp.asarray(cat("forward")[idx]), move_dir=jnp.asarray(cat("move")[idx])),
        task_sign=jnp.asarray(signs[cvi]),
        camera=Camera(K=jnp.asarray(K_all[cvi], jnp.float32),
                      world_from_cam=jnp.asarray(W_all[cvi], jnp.float32)),
        valid=jnp.asarray(np.arange(V * C) < n_real),
    )
    pixel = np.concatenate([cd.pixel for _, cd in cand])
    return Prepared(job, scene, trials, views, view_reason, cv, pixel, time.perf_counter() - t0)


def validate(prep: Prepared, backend: str, preset: str, threads: int | None = None) -> Outcome:
    """Runs the job's candidate trials on the chosen backend (``mjx`` or ``native``).

    ``threads``: native rollout threads (default: all cores); ignored by ``mjx``.
    """
    proto = sim_config.get_preset(preset)
    if backend == "mjx":
        fn = rollout.make_rollout_fn(prep.scene, proto)
        out = fn.jitted.lower(prep.trials).compile()(prep.trials)
    elif backend == "native":
        out = native.make_native_rollout_fn(prep.scene, proto, threads=threads)(prep.trials)
    else:
        raise ValueError(f"unknown backend {backend!r}; use mjx or native")
    return jax.tree_util.tree_map(np.asarray, out)


def _pad_q(q: np.ndarray) -> np.ndarray:
    out = np.full((q.shape[0], MAX_OBJ_Q), np.nan, np.float32)
    out[:, : q.shape[1]] = q[:, :MAX_OBJ_Q]
    return out


def assemble_shard(prep: Prepared, out: Outcome | None, cfg: DataConfig) -> dict:
    """Samples (kept successes) and the attempt log of one job, as arrays (``SCHEMA``)."""
    n_att = len(prep.cand_view)
    success = (np.asarray(out.success)[:n_att] if out is not None else np.zeros(0, bool))
    kept = np.zeros(n_att, bool)
    for v in np.unique(prep.cand_view):
        ids = np.nonzero((prep.cand_view == v) & success)[0][: cfg.keep_per_view]
        kept[ids] = True
    sel = np.nonzero(kept)[0]
    log = dict(view_reason=prep.view_reason, att_view=prep.cand_view.astype(np.int16),
               att_pixel=prep.cand_pixel.astype(np.int32),
               att_reason=(np.asarray(out.reason)[:n_att].astype(np.int8) if out is not None
                           else np.zeros(0, np.int8)),
               att_success=success, att_kept=kept)
    arr = {k: np.asarray(v) for k, v in log.items()}
    t = prep.trials
    pick = lambda x: np.asarray(x)[sel]
    views = prep.cand_view[sel].astype(int)
    n = len(sel)
    job, sc = prep.job, prep.scene
    if n:
        pose = Pose(*(jnp.asarray(pick(getattr(t.pose, f)))
                      for f in ("contact", "up", "forward", "move_dir")))
        cam = Camera(K=jnp.asarray(pick(t.camera.K)),
                     world_from_cam=jnp.asarray(pick(t.camera.world_from_cam)))
        pr = jax.tree_util.tree_map(np.asarray, draw.prompt_from_pose(pose, cam))
        pw = np.stack([np.asarray(x) for x in (pose.contact, pose.up, pose.forward,
                                               pose.move_dir)], 1)
        pc = np.concatenate([np.asarray(geometry.world_to_cam(pose.contact, cam))[:, None],
                             text.camera_directions(pose, cam)], 1)
        task = np.where(pick(t.task_sign) > 0, "pull", "push")
        qs = {lv: [] for lv in templates.LEVELS}
        answers = []
        for i in range(n):
            pri = jax.tree_util.tree_map(lambda x, i=i: x[i], pr)
            for lv in templates.LEVELS:
                qs[lv].append(text.question_for(pri, lv, task[i]))
            answers.append(text.answer_for(pri, jax.tree_util.tree_map(lambda x, i=i: x[i], pose),
                                           jax.tree_util.tree_map(lambda x, i=i: x[i], cam)))
        arr.update(
            rgb=np.stack([prep.views["rgb"][v] for v in views]),
            depth=np.stack([prep.views["depth"][v] for v in views]),
            seg=np.stack([prep.views["seg"][v] for v in views]),
            target_mask=np.stack([prep.views["mask"][v] for v in views]),
            K=pick(t.camera.K).astype(np.float32),
            world_from_cam=pick(t.camera.world_from_cam).astype(np.float32),
            pose_world=pw.astype(np.float32), pose_cam=pc.astype(np.float32),
            pixel=prep.cand_pixel[sel].astype(np.int32),
            contact_px=pr.contact_px.astype(np.float32), up_px=pr.up_px.astype(np.float32),
            forward_px=pr.forward_px.astype(np.float32), move_px=pr.move_px.astype(np.float32),
            prompt_valid=pr.valid.astype(bool),
            **{f"question_{lv}": np.array(qs[lv]) for lv in templates.LEVELS},
            answer=np.array(answers),
            task_sign=pick(t.task_sign).astype(np.int8),
            object_qpos=_pad_q(pick(t.object_qpos)),
            target_q=np.asarray(out.joint_init)[sel].astype(np.float32),
            joint_delta=np.asarray(out.joint_delta)[sel].astype(np.float32),
            view=views.astype(np.int16),
        )
    else:
        # No sample: every SCHEMA field as an empty array of its shape and dtype.
        for k, (shape, dtype, _) in SCHEMA.items():
            dims = [0] + [int(d) for d in shape.strip("[]").split(",")[1:]]
            arr[k] = np.zeros(dims, "<U1" if dtype == "str" else dtype)
    arr.update(scale=np.full(n, sc.scale, np.float32), object_id=np.full(n, job.object_id),
               category=np.full(n, job.category), joint=np.full(n, job.joint),
               split=np.full(n, job.split), n=np.array(n))
    arr["meta"] = np.array(json.dumps(dict(job=dataclasses.asdict(job), scale=sc.scale,
                                           n_pairs=sc.n_pairs, prep_s=prep.prep_s,
                                           body_names=_body_names(sc))))
    return arr


def _body_names(scene: Scene) -> list[str]:
    import mujoco

    m = scene.mj_model
    return [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) or "" for i in range(m.nbody)]


def shard_path(out_dir: Path, index: int) -> Path:
    """Path of job ``index``'s shard."""
    return Path(out_dir) / f"shard_{index:05d}.npz"


def write_atomic(path: Path, arrays: dict) -> None:
    """Writes an ``.npz`` via a temp file in the same folder and an atomic rename."""
    fileio.write_npz(path, arrays, compressed=True, fsync=True)


def write_json_atomic(path: Path, obj) -> None:
    """Writes ``obj`` as indented JSON via a temp file in the same folder and an atomic rename."""
    fileio.write_json(path, obj)


def shard_count(path: Path) -> int:
    """Number of samples in a finished shard."""
    with np.load(path) as f:
        return int(f["n"])


def summarize(out_dir: str | Path) -> dict:
    """Samples per category and split, attempts, yield and reason counts over all shards."""
    out_dir = Path(out_dir)
    per_cat: dict[str, dict] = {}
    per_split: dict[str, int] = {}
    reasons = dict.fromkeys(constants.REASONS, 0)
    view_reasons = dict.fromkeys(candidates.VIEW_REASONS, 0)
    total = 0
    shards = sorted(out_dir.glob("shard_*.npz"))
    for p in shards:
        with np.load(p) as f:
            meta = json.loads(str(f["meta"]))
            cat = meta["job"]["category"]
            c = per_cat.setdefault(cat, dict(samples=0, views=0, attempts=0, successes=0))
            n = int(f["n"])
            c["samples"] += n
            c["views"] += int(len(f["view_reason"]))
            c["attempts"] += int(len(f["att_reason"]))
            c["successes"] += int(f["att_success"].sum())
            sp = meta["job"]["split"]
            per_split[sp] = per_split.get(sp, 0) + n
            total += n
            for r in f["att_reason"]:
                reasons[constants.REASONS[int(r)]] += 1
            for r in f["view_reason"]:
                view_reasons[candidates.VIEW_REASONS[int(r)]] += 1
    for c in per_cat.values():
        c["yield"] = c["successes"] / c["attempts"] if c["attempts"] else 0.0
    return dict(samples=total, shards=len(shards), per_category=per_cat, per_split=per_split,
                attempt_reasons=reasons, view_reasons=view_reasons)


def generate(cfg: DataConfig, out_dir: str | Path, assets_root: str | Path | None = None,
             progress: bool = True, max_jobs: int | None = None, log_jobs: bool = False,
             job_fn=None) -> dict:
    """Generates (or resumes) a dataset.

    Args:
      cfg: the data config.
      out_dir: dataset folder (created); holds ``config.json``, ``schema.json``, the shards and
        ``summary.json``.
      assets_root: converted objects (``partnet`` source).
      progress: show a progress bar.
      max_jobs: stop after this many jobs in total (finished ones count).
      log_jobs: print one line per finished job (samples, timings).
      job_fn: the per-job function (default ``run_job``; same signature, module level so worker
        processes can import it).

    Returns:
      The summary (also written to ``summary.json``).
    """
    from tqdm import tqdm

    job_fn = job_fn or run_job
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cfg_json = json.dumps(dataclasses.asdict(cfg), sort_keys=True)
    cfg_path = out_dir / "config.json"
    if cfg_path.is_file() and json.loads(cfg_path.read_text()) != json.loads(cfg_json):
        raise ValueError(f"{out_dir} holds a dataset of another config ({cfg_path}); use a new "
                         "folder or the same config to resume")
    write_json_atomic(cfg_path, json.loads(cfg_json))
    write_json_atomic(out_dir / "schema.json", dict(version=SCHEMA_VERSION, samples=SCHEMA,
                                                     log=LOG_FIELDS))
    backend = sim_config.resolve_backend(cfg.backend)
    jobs = plan_jobs(cfg, assets_root)[:max_jobs]
    done = {j.index: shard_count(shard_path(out_dir, j.index)) for j in jobs
            if shard_path(out_dir, j.index).is_file()}
    total = sum(done.values())
    todo = [j for j in jobs if j.index not in done]
    bar = tqdm(total=len(jobs), initial=len(done), desc=f"datagen {cfg.name}", unit="job",
               disable=not progress)
    bar.set_postfix(samples=total)
    t_start = time.perf_counter()

    failures: list[dict] = []

    def record(job: Job, res: tuple[int, dict]) -> int:
        n, info = res
        if "error" in info:
            failures.append(dict(job=job.index, object=job.object_id, joint=job.joint,
                                 error=info["error"]))
            bar.write(f"job {job.index} {job.object_id}/{job.joint} failed: {info['error']}")
        elif log_jobs:
            bar.write(f"job {job.index} {job.object_id}/{job.joint}: {n} samples of "
                      f"{info['attempts']} attempts, prepare {info['prep_s']:.1f} s, "
                      f"validate {info['sim_s']:.1f} s, t = {time.perf_counter() - t_start:.0f} s")
        bar.update(1)
        bar.set_postfix(samples=total + n)
        return n

    reached = lambda: cfg.target_samples and total >= cfg.target_samples
    workers = cfg.workers if cfg.workers > 0 else (os.cpu_count() or 1)
    if workers <= 1:
        for job in todo:
            if reached():
                break
            total += record(job, job_fn(job, cfg, assets_root, out_dir, backend))
    else:
        # Jobs run in worker processes (spawned, so no GPU or GL state is forked): threads were
        # measured GIL-bound here (MJX tracing, candidate sampling and assembly are Python).
        # Each worker's native rollouts get cpu_count // workers threads.
        import multiprocessing

        threads = max(1, (os.cpu_count() or 1) // workers)
        jobs_iter = iter(todo)
        broken = True
        while broken:  # a worker that dies (a native crash) fails its jobs; a new pool goes on
            broken = False
            with concurrent.futures.ProcessPoolExecutor(
                    workers, mp_context=multiprocessing.get_context("spawn"),
                    initializer=_init_worker, initargs=(backend,)) as pool:
                pending: dict = {}
                while True:
                    while len(pending) < workers and not reached() and not broken:
                        job = next(jobs_iter, None)
                        if job is None:
                            break
                        pending[pool.submit(job_fn, job, cfg, assets_root, out_dir, backend,
                                            threads)] = job
                    if not pending:
                        break
                    fin, _ = concurrent.futures.wait(
                        pending, return_when=concurrent.futures.FIRST_COMPLETED)
                    for f in fin:
                        job = pending.pop(f)
                        try:
                            res = f.result()
                        except BrokenProcessPool as e:
                            broken = True
                            res = 0, dict(error=f"worker process died ({e}); a rerun retries "
                                                "the job")
                        total += record(job, res)
    bar.close()
    summary = summarize(out_dir)
    summary.update(config=cfg.name, backend=backend, device=sim_config.device_name(),
                   wall_s_this_run=time.perf_counter() - t_start, failed_jobs=failures)
    write_json_atomic(out_dir / "summary.json", summary)
    return summary


def run_job(job: Job, cfg: DataConfig, assets_root, out_dir: Path, backend: str,
            threads: int | None = None) -> tuple[int, dict]:
    """Prepares, validates and writes one job's shard; returns ``(samples, info)``.

    A failing job (bad object, broken mesh) is not raised: ``info["error"]`` names it and a
    rerun retries it, so one bad object never stops the run.
    """
    try:
        prep = prepare_job(job, cfg, assets_root, threads=threads)
        t0 = time.perf_counter()
        out = (validate(prep, backend, cfg.preset, threads=threads)
               if prep.trials is not None else None)
        sim_s = time.perf_counter() - t0
        arrays = assemble_shard(prep, out, cfg)
        write_atomic(shard_path(out_dir, job.index), arrays)
    except Exception as e:  # skipped with its reason (see docstring)
        return 0, dict(error=f"{type(e).__name__}: {e}")
    return int(arrays["n"]), dict(attempts=len(prep.cand_view), prep_s=prep.prep_s, sim_s=sim_s)


def _init_worker(backend: str) -> None:
    """Worker-process setup, before JAX starts a backend: native workers stay off the GPU
    (their JAX work is small host math), MJX workers allocate GPU memory on demand."""
    if backend == "native":
        jax.config.update("jax_platforms", "cpu")
    else:
        os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"
