"""Eval trial sets: per (object, joint) scene, views with a validated, perturbation-robust GT pose.

A trial set is built once and reused unchanged by every policy, so the rows of a table are
compared on the same trials. One *group* is one scene job of the data generator
(``data.generate.prepare_job``: scale, settled object states, protocol cameras, GT candidates
on the target link's visible mask). Its candidates are validated with the config's preset; per
view, up to ``robust_candidates`` successful candidates are then re-run ``n_perturb`` times
with the contact moved ``perturb_mm`` and the approach tilted ``perturb_deg`` at random
(``geometry.perturb_pose``), and the candidate with the highest robust fraction is kept if it
reaches ``min_robust``. A view without such a candidate gives no trial (its reason is logged).

Scenes, cameras and poses are stored (``group_{i:05d}.npz``, written atomically, skipped on
restart); renders are recomputed at evaluation with nominal lights (``SceneRenderer``, no
jitter), so the files stay small.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax import geometry
from crayon_jax.data import generate
from crayon_jax.data.config import DataConfig
from crayon_jax.names import pick
from crayon_jax.sim import config as sim_config
from crayon_jax.types import Camera, Outcome, Pose, Trial

TRIALSET_VERSION = 1
EVAL_SPLITS = ("test_seen", "test_unseen")


@dataclasses.dataclass(frozen=True)
class TrialSetConfig:
    """How an eval trial set is drawn (PROTOCOL.md §1 scenes, §4 GT poses).

    Attributes:
      name: config name.
      source: ``fixtures`` or ``partnet`` (converted objects under an assets root).
      objects: fixture names or object ids; empty = every converted object of ``splits``.
      splits: which splits' objects (``test_seen``, ``test_unseen``, or ``train``).
      views_per_scene: views (settled state + camera + task) per (object, joint) scene; each
        view gives at most one trial.
      candidates_per_view: GT candidates sampled per view on the target link's visible mask.
      rounds: scene jobs per (object, joint), each with its own scale (a new compile).
      tasks, scale_range, approach_noise, settle_steps: as ``data.config.DataConfig``.
      preset: the preset that validates GT candidates (``collection_clear``: strict with
        |dq| > 0.1, hand started with its fingertips 8 cm off P; ``sim/config.py`` gives the
        measurement behind the standoff).
      robust_preset: the preset the perturbed copies are scored with (the eval headline).
      robust_candidates: successful candidates per view tested under perturbation.
      n_perturb: perturbed copies per tested candidate.
      perturb_mm, perturb_deg: contact moved this far (random direction) and approach (with
        the finger axis) tilted this much (random axis) in each copy.
      min_robust: a candidate is kept only if at least this fraction of its copies succeed.
      backend: ``native`` (default: validation is a few hundred trials per scene, cheap on
        host cores and built in parallel processes) | ``mjx`` | ``auto``.
      seed: root seed (group i draws from ``(seed, i)``).
      doc: what it is for, command, runtime.
    """

    name: str
    source: str = "partnet"
    objects: tuple[str, ...] = ()
    splits: tuple[str, ...] = EVAL_SPLITS
    views_per_scene: int = 16
    candidates_per_view: int = 16
    rounds: int = 1
    tasks: tuple[str, ...] = ("pull", "push")
    scale_range: tuple[float, float] = (0.7, 1.2)
    approach_noise: float = 0.05
    settle_steps: int = 500
    preset: str = "collection_clear"
    robust_preset: str = "strict_clear"
    robust_candidates: int = 3
    n_perturb: int = 8
    perturb_mm: float = 3.0
    perturb_deg: float = 3.0
    min_robust: float = 0.75
    backend: str = "native"
    seed: int = 1234
    doc: str = ""

    def data_config(self, split: str) -> DataConfig:
        """The data-generator config whose scene jobs this trial set reuses."""
        return DataConfig(
            name=f"trialset_{self.name}", source=self.source, objects=self.objects, split=split,
            views_per_job=self.views_per_scene, candidates_per_view=self.candidates_per_view,
            keep_per_view=1, rounds=self.rounds, tasks=self.tasks,
            scale_range=self.scale_range, approach_noise=self.approach_noise,
            settle_steps=self.settle_steps, preset=self.preset, backend=self.backend,
            workers=1, seed=self.seed)


CONFIGS = {
    "debug": TrialSetConfig(
        name="debug", source="fixtures", objects=("cabinet", "chest"), splits=("test_seen",),
        views_per_scene=4, candidates_per_view=8, robust_candidates=2, n_perturb=4,
        backend="native",
        doc="CI: the fixture cabinet (drawer, door) and chest (lid), 3 groups x 4 views; "
            "~30 s on 2 CPU cores."),
    "quick": TrialSetConfig(
        name="quick", views_per_scene=8, candidates_per_view=12, robust_candidates=2,
        n_perturb=6, backend="native",
        doc="README main job: a handful of shared objects (--ids) from both test splits, "
            "8 views per joint."),
    "shared": TrialSetConfig(
        name="shared", views_per_scene=16, candidates_per_view=16,
        doc="Every converted shared object of test_seen + test_unseen, 16 views per joint."),
    "large": TrialSetConfig(
        name="large", views_per_scene=48, candidates_per_view=16, seed=4321,
        doc="The GPU sweep's set: every converted shared object of test_seen + test_unseen, "
            "48 views per joint (3x `shared`, other seeds); ~40 min on 2 CPU cores with "
            "--trialset-workers 2, a few minutes with 14."),
    "xl": TrialSetConfig(
        name="xl", views_per_scene=192, candidates_per_view=16, seed=2468,
        doc="The GPU throughput sweep's set: every converted shared object of test_seen + "
            "test_unseen, 192 views per joint (4x `large`, other seeds), so a scene group "
            "holds ~60 trials instead of ~15 and its fixed costs (scene build, renderer, "
            "program loads) are shared by 4x the trials (4,465 trials); 27 min on 2 CPU cores "
            "with --trialset-workers 2."),
    "unseen_xl": TrialSetConfig(
        name="unseen_xl", splits=("test_unseen",), views_per_scene=96, rounds=2, seed=8765,
        doc="Unseen categories only, 4x the views of `large` (two scales per joint, 96 views "
            "each, other seeds), so an unseen rate is known to about +-4 points instead of "
            "+-9: `crayon-eval --trialset unseen_xl --trialset-dir .trialset_unseen_xl "
            "--split unseen --policy oracle --level d --backend native --trialset-workers 2` "
            "(435 trials: 303 Box, 76 Laptop, 54 TrashCan, 2 KitchenPot; 12 min on 2 CPU "
            "cores)."),
}


def get_config(name: str, **overrides) -> TrialSetConfig:
    """A named trial-set config, optionally with fields replaced.

    Raises:
      KeyError: unknown name (with a did-you-mean suggestion).
    """
    return pick(CONFIGS, name, "trial-set config", **overrides)


def plan_groups(cfg: TrialSetConfig, assets_root=None) -> list[generate.Job]:
    """The scene jobs of every requested split, renumbered 0..n-1 in split order.

    Raises:
      ValueError: no object of any requested split (or a bad source / assets root).
    """
    jobs, errors = [], []
    for split in cfg.splits:
        try:
            part = generate.plan_jobs(cfg.data_config(split), assets_root)
        except ValueError as e:
            errors.append(str(e))
            continue
        if cfg.source == "partnet" and cfg.objects:  # explicit ids: plan_jobs keeps all splits
            part = [j for j in part if j.split == split]
        jobs += part
    missing = sorted(set(cfg.objects) - {j.object_id for j in jobs})
    if missing:
        raise ValueError(f"trial set {cfg.name!r}: object(s) {missing} are not converted objects "
                         f"of split(s) {list(cfg.splits)} (see crayon_jax/data/splits_shared.json"
                         "); pick ids of those splits or pass --split")
    if not jobs:
        raise ValueError(f"trial set {cfg.name!r}: no scene to evaluate; " + "; ".join(errors))
    return [dataclasses.replace(j, index=i) for i, j in enumerate(jobs)]


def group_path(root: Path, index: int) -> Path:
    """Path of group ``index``'s file."""
    return Path(root) / f"group_{index:05d}.npz"


def _run(prep_scene, trials: Trial, backend: str, preset: str, threads: int | None = None
         ) -> Outcome:
    from crayon_jax.sim import native, rollout

    proto = sim_config.get_preset(preset)
    if backend == "mjx":
        out = rollout.make_rollout_fn(prep_scene, proto)(trials)
    else:
        out = native.make_native_rollout_fn(prep_scene, proto, threads=threads)(trials)
    return jax.tree_util.tree_map(np.asarray, out)


def robust_fractions(scene, base: Trial, key: jax.Array, n_perturb: int, mm: float, deg: float,
                     backend: str, preset: str, threads: int | None = None) -> np.ndarray:
    """Fraction of ``n_perturb`` perturbed copies of each trial that succeed.

    Args:
      scene: the scene; base: trials ``[N]``; key: PRNG key; n_perturb: copies per trial;
      mm, deg: perturbation sizes; backend: ``mjx`` or ``native``; preset: scoring preset;
      threads: native rollout threads (default all cores).

    Returns:
      ``[N]`` float fractions.
    """
    n = base.task_sign.shape[0]
    rep = jax.tree_util.tree_map(lambda x: jnp.repeat(x, n_perturb, axis=0), base)
    pose = jax.vmap(lambda k, p: geometry.perturb_pose(k, p, mm * 1e-3, np.radians(deg)))(
        jax.random.split(key, n * n_perturb), rep.pose)
    out = _run(scene, rep.replace(pose=pose), backend, preset, threads)
    return out.success.reshape(n, n_perturb).mean(axis=1)


def build_group(job: generate.Job, cfg: TrialSetConfig, assets_root, backend: str,
                threads: int | None = None) -> dict:
    """Renders, validates and robustness-checks one scene job; returns the group's arrays.

    Keys (V' kept views): ``object_qpos [V', n_obj_q]``, ``K [V', 3, 3]``,
    ``world_from_cam [V', 4, 4]``, ``pose_world [V', 4, 3]`` (rows P, z, y, M),
    ``task_sign [V']``, ``robust_frac [V']``, ``view [V']``, ``view_status [V]`` (str: ``ok``,
    a view reason, ``no_gt_success`` or ``not_robust``), ``scale``, ``meta`` (json).
    """
    dcfg = cfg.data_config(job.split)
    prep = generate.prepare_job(job, dcfg, assets_root, threads=threads)
    V = dcfg.views_per_job
    from crayon_jax.data import candidates

    status = np.array([candidates.VIEW_REASONS[int(r)] for r in prep.view_reason], dtype="<U16")
    kept_rows: list[int] = []
    fracs: list[float] = []
    if prep.trials is not None:
        out = _run(prep.scene, prep.trials, backend, cfg.preset, threads)
        n_att = len(prep.cand_view)
        ok = np.asarray(out.success)[:n_att] & np.asarray(prep.trials.valid)[:n_att]
        tested = []
        for v in range(V):
            rows = np.nonzero((prep.cand_view == v) & ok)[0][: cfg.robust_candidates]
            if status[v] == "ok" and not len(rows):
                status[v] = "no_gt_success"
            tested += [(v, int(r)) for r in rows]
        if tested:
            idx = np.array([r for _, r in tested])
            base = jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)[idx]), prep.trials)
            key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed + 1), job.index)
            frac = robust_fractions(prep.scene, base, key, cfg.n_perturb, cfg.perturb_mm,
                                    cfg.perturb_deg, backend, cfg.robust_preset, threads)
            for v in sorted({v for v, _ in tested}):
                mine = [(f, r) for (vv, r), f in zip(tested, frac, strict=True) if vv == v]
                best_f, best_r = max(mine, key=lambda t: t[0])  # first best on ties
                if best_f >= cfg.min_robust:
                    kept_rows.append(best_r)
                    fracs.append(float(best_f))
                else:
                    status[v] = "not_robust"
    t = prep.trials
    sel = np.array(kept_rows, int)
    kept = (lambda x: np.asarray(x)[sel]) if len(sel) else None
    n_q = prep.scene.n_obj_q
    if len(sel):
        pose = np.stack([kept(getattr(t.pose, f)) for f in ("contact", "up", "forward",
                                                          "move_dir")], 1)
        arrays = dict(object_qpos=kept(t.object_qpos).astype(np.float32),
                      K=kept(t.camera.K).astype(np.float32),
                      world_from_cam=kept(t.camera.world_from_cam).astype(np.float32),
                      pose_world=pose.astype(np.float32),
                      task_sign=kept(t.task_sign).astype(np.float32),
                      view=prep.cand_view[sel].astype(np.int16))
    else:
        arrays = dict(object_qpos=np.zeros((0, n_q), np.float32), K=np.zeros((0, 3, 3), np.float32),
                      world_from_cam=np.zeros((0, 4, 4), np.float32),
                      pose_world=np.zeros((0, 4, 3), np.float32),
                      task_sign=np.zeros(0, np.float32), view=np.zeros(0, np.int16))
    arrays.update(robust_frac=np.array(fracs, np.float32), view_status=status,
                  scale=np.array(prep.scene.scale, np.float32), n=np.array(len(sel)),
                  meta=np.array(json.dumps(dict(job=dataclasses.asdict(job),
                                                scale=prep.scene.scale,
                                                n_pairs=prep.scene.n_pairs,
                                                version=TRIALSET_VERSION))))
    return arrays


def _config_json(cfg: TrialSetConfig) -> dict:
    d = dataclasses.asdict(cfg)
    d.pop("doc")
    return json.loads(json.dumps(d, sort_keys=True))


def _build_and_write(job: generate.Job, cfg: TrialSetConfig, assets_root, backend: str,
                     path: Path, threads: int | None = None) -> tuple[int, str | None]:
    """Builds and writes one group; returns (trials, error or None). Module level: runs in
    worker processes too."""
    try:
        arrays = build_group(job, cfg, assets_root, backend, threads)
    except Exception as e:  # one bad object is skipped with its reason (module doc)
        return 0, f"{type(e).__name__}: {e}"
    generate.write_atomic(path, arrays)
    return int(arrays["n"]), None


def _init_worker() -> None:
    import jax as _jax

    _jax.config.update("jax_platforms", "cpu")  # native validation; host math only


def build(cfg: TrialSetConfig, out_dir: str | Path, assets_root=None, progress: bool = True,
          workers: int = 1) -> dict:
    """Builds (or resumes) a trial set: one ``group_*.npz`` per scene job.

    A group that fails (a bad object) is logged in ``summary.json`` with its error and retried
    by a rerun; it never stops the others.

    Args:
      cfg: the trial-set config; out_dir: folder (created; holds ``config.json``,
        ``plan.json`` (the scene jobs, fixed at the first build), the groups and
        ``summary.json``); assets_root: converted objects (``partnet``); progress: a bar;
      workers: groups built at once in spawned processes (native backend only; 1 = here).

    Returns:
      the summary (trials per split and category, view statuses, failed groups).

    Raises:
      ValueError: ``out_dir`` holds a trial set of another config.
    """
    from tqdm import tqdm

    out_dir = Path(out_dir)
    want = dict(version=TRIALSET_VERSION, config=_config_json(cfg))
    cfg_path = out_dir / "config.json"
    have = json.loads(cfg_path.read_text()) if cfg_path.is_file() else want
    if have != want:
        old_cfg, new_cfg = have.get("config", {}), want["config"]
        diff = [f"{k}: {old_cfg.get(k)!r} there, {new_cfg.get(k)!r} asked"
                for k in sorted(set(old_cfg) | set(new_cfg)) if old_cfg.get(k) != new_cfg.get(k)]
        if have.get("version") != want["version"]:
            diff.insert(0, f"version: {have.get('version')!r} there, {want['version']!r} here")
        raise ValueError(f"{out_dir} holds a trial set of another config ({cfg_path}; "
                         f"{'; '.join(diff)}); use a new folder or the same settings (e.g. the "
                         "same --split) to resume")
    backend = sim_config.resolve_backend(cfg.backend)
    # The plan is fixed at the first build (plan.json): objects converted later do not shift
    # group indices, so a resumed or reused trial set is the same set. Nothing is written
    # before the plan stands (a bad id leaves no folder behind).
    plan_path = out_dir / "plan.json"
    if plan_path.is_file():
        jobs = [generate.Job(**j) for j in json.loads(plan_path.read_text())]
    else:
        jobs = plan_groups(cfg, assets_root)
        out_dir.mkdir(parents=True, exist_ok=True)
        generate.write_json_atomic(plan_path, [dataclasses.asdict(j) for j in jobs])
    generate.write_json_atomic(cfg_path, want)
    failures = []
    todo = [j for j in jobs if not group_path(out_dir, j.index).is_file()]
    bar = tqdm(total=len(jobs), initial=len(jobs) - len(todo), desc=f"trial set {cfg.name}",
               unit="scene", disable=not progress)

    def record(job, res):
        n, err = res
        if err is not None:
            failures.append(dict(group=job.index, object=job.object_id, joint=job.joint,
                                 error=err))
            bar.write(f"group {job.index} {job.object_id}/{job.joint} failed: {err}")
        bar.update(1)
        bar.set_postfix(trials=n)

    if workers <= 1 or backend != "native" or len(todo) <= 1:
        for job in todo:
            record(job, _build_and_write(job, cfg, assets_root, backend,
                                         group_path(out_dir, job.index)))
    else:
        import concurrent.futures
        import multiprocessing

        with concurrent.futures.ProcessPoolExecutor(
                workers, mp_context=multiprocessing.get_context("spawn"),
                initializer=_init_worker) as pool:
            threads = max(1, (os.cpu_count() or 1) // workers)
            futs = {pool.submit(_build_and_write, job, cfg, assets_root, backend,
                                group_path(out_dir, job.index), threads): job for job in todo}
            for f in concurrent.futures.as_completed(futs):
                try:
                    res = f.result()
                except Exception as e:  # a worker that died (native crash)
                    res = 0, f"worker process died: {e}; a rerun retries the group"
                record(futs[f], res)
    bar.close()
    summary = summarize(out_dir)
    summary.update(config=cfg.name, backend=backend, failed_groups=failures,
                   planned_groups=len(jobs))
    generate.write_json_atomic(out_dir / "summary.json", summary)
    return summary


@dataclasses.dataclass(frozen=True)
class Group:
    """One stored scene group (host numpy).

    Attributes:
      index: group index; object_id, category, joint, split, source: the scene; scale: s.
      trials: Trial ``[N]`` (valid all True); robust_frac ``[N]``; view ``[N]``.
    """

    index: int
    object_id: str
    category: str
    joint: str
    split: str
    source: str
    scale: float
    trials: Trial
    robust_frac: np.ndarray
    view: np.ndarray

    @property
    def n(self) -> int:
        """Trials in the group."""
        return int(self.robust_frac.shape[0])


def load_group(path: Path) -> Group:
    """Reads one ``group_*.npz`` back as a Group."""
    with np.load(path) as f:
        meta = json.loads(str(f["meta"]))
        job = meta["job"]
        pw = f["pose_world"]
        n = int(f["n"])
        trials = Trial(
            object_qpos=f["object_qpos"],
            pose=Pose(contact=pw[:, 0], up=pw[:, 1], forward=pw[:, 2], move_dir=pw[:, 3]),
            task_sign=f["task_sign"],
            camera=Camera(K=f["K"], world_from_cam=f["world_from_cam"]),
            valid=np.ones(n, bool))
        return Group(index=int(job["index"]), object_id=job["object_id"],
                     category=job["category"], joint=job["joint"], split=job["split"],
                     source=job["source"], scale=float(f["scale"]), trials=trials,
                     robust_frac=f["robust_frac"], view=f["view"])


def load(root: str | Path) -> list[Group]:
    """Every group of a trial-set folder, in index order.

    Raises:
      FileNotFoundError: not a trial set (no ``config.json``) or no groups yet.
    """
    root = Path(root)
    if not (root / "config.json").is_file():
        raise FileNotFoundError(f"{root} is not a trial set (no config.json); build one with "
                                "crayon-eval --trialset ... or experiments.eval")
    paths = sorted(root.glob("group_*.npz"))
    if not paths:
        raise FileNotFoundError(f"trial set {root} has no groups yet; rerun its build")
    return [load_group(p) for p in paths]


def summarize(root: str | Path) -> dict:
    """Trials per split and category, and view statuses, over the stored groups."""
    per_split: dict[str, int] = {}
    per_cat: dict[str, dict] = {}
    status: dict[str, int] = {}
    robust = []
    for p in sorted(Path(root).glob("group_*.npz")):
        g = load_group(p)
        with np.load(p) as f:
            for s in f["view_status"]:
                status[str(s)] = status.get(str(s), 0) + 1
        per_split[g.split] = per_split.get(g.split, 0) + g.n
        c = per_cat.setdefault(g.category, dict(split=g.split, trials=0, scenes=0))
        c["trials"] += g.n
        c["scenes"] += 1
        robust += list(g.robust_frac)
    return dict(trials=int(sum(per_split.values())), per_split=per_split, per_category=per_cat,
                view_status=status,
                robust_frac_mean=float(np.mean(robust)) if robust else float("nan"))
