"""Training run: samples from a dataset folder -> steps -> exact-answer rate.

With a checkpoint folder the run saves its state every ``cfg.ckpt_every`` steps and at the end
(``train.checkpoint``), and a run started again on the same folder goes on from the last saved
step: same batches in the same order, same history, same result as one uninterrupted run.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import time
from pathlib import Path

import jax
import numpy as np
import optax
from flax import nnx

from crayon_jax import fileio
from crayon_jax.data import loader
from crayon_jax.model import config as mc
from crayon_jax.model import decode
from crayon_jax.model.policy import make_policy_fn
from crayon_jax.model.tokenizer import get_tokenizer
from crayon_jax.prompts import templates
from crayon_jax.train import checkpoint
from crayon_jax.train.answers import (  # noqa: F401  (re-exported: loop.accuracy etc.)
    CONTACT_TOL_PX,
    DIR_TOL_DEG,
    DIRECTIONS,
    accuracy,
    answer_errors,
    init_number_tokens,
    make_scorer,
    number_features,
)
from crayon_jax.train.config import TrainConfig
from crayon_jax.train.step import (
    LossWeights,
    TrainBatch,
    batch_from_loader,
    check_same,
    data_mesh,
    from_writer,
    host,
    host_tree,
    make_train_step,
    put_global,
    replicated,
    shard_batch,
)


def load_samples(root: str | Path, cfg: TrainConfig) -> tuple[list[loader.Batch], int]:
    """The first ``cfg.n_samples`` samples (all if 0) as loader Batches of ``cfg.batch_size``.

    Returns:
      the loader batches (a last partial one padded, ``valid`` False) and the prompt length L
      that fits all their prompts.
    """
    its = loader.iterate_batches(root, cfg.batch_size, level=cfg.level, shuffle=True,
                                 seed=cfg.seed)
    n_batches = -(-cfg.n_samples // cfg.batch_size) if cfg.n_samples else None
    raw = list(itertools.islice(its, n_batches))
    if cfg.n_samples and sum(int(b.valid.sum()) for b in raw) < cfg.n_samples:
        raise ValueError(f"{root}: fewer than n_samples={cfg.n_samples} samples")
    tok = get_tokenizer()
    L = max(len(tok.prompt_ids(str(q))) for b in raw for q in b.question)
    return raw, L


def exact_answers(model, batches: list[TrainBatch], answers: list[str]
                  ) -> tuple[list[str], np.ndarray]:
    """Greedy constrained decoding (the jitted policy) of every valid example, vs its text.

    Args:
      model: VLA; batches: TrainBatches; answers: ground-truth texts of their valid examples
        in order.

    Returns:
      decoded texts (each parsed by ``templates.parse_answer``, which raises on a malformed
      one) and ``[n]`` bool, text equal to the ground truth.
    """
    policy = make_policy_fn(model)
    texts = []
    for b in batches:
        ids = np.asarray(policy(b.observation()).answer_tokens)
        texts += [t for t, v in zip(decode.answer_texts(ids), np.asarray(b.valid), strict=True)
                  if v]
    for t in texts:
        templates.parse_answer(t)
    return texts, np.array([t == a for t, a in zip(texts, answers, strict=True)], bool)


def schedule(cfg: TrainConfig) -> optax.Schedule:
    """Warm-up from 0 to ``cfg.lr`` over ``cfg.warmup`` steps, then cosine decay to
    ``cfg.lr * cfg.end_lr_frac`` at ``cfg.steps``."""
    return optax.warmup_cosine_decay_schedule(0.0, cfg.lr, cfg.warmup, cfg.steps,
                                              cfg.lr * cfg.end_lr_frac)


def make_run_step(cfg: TrainConfig, prompt_len: int, model=None, mesh=None):
    """The jitted step and initial TrainState of ``cfg`` (model from ``cfg.seed``, Adam on the
    warm-up + cosine schedule, after a global-norm clip when ``cfg.clip_norm`` > 0; loss
    weights and freeze filter of the config).

    Args:
      cfg: TrainConfig; prompt_len: L, the model's ``max_prompt_len``.
      model: start from this model instead of a fresh one (stage 2); its config must have
        ``max_prompt_len == prompt_len``.
      mesh: data-parallel mesh (``step.data_mesh``); None: one device.

    Returns:
      ``(step, state)`` as ``step.make_train_step`` returns them.
    """
    if model is None:
        mcfg = dataclasses.replace(cfg.model_config(), max_prompt_len=prompt_len)
        model = mcfg.create(jax.random.key(cfg.seed))
        if cfg.number_init:
            init_number_tokens(model)
    tx = optax.adam(schedule(cfg))
    if cfg.clip_norm > 0:
        tx = optax.chain(optax.clip_by_global_norm(cfg.clip_norm), tx)
    weights = dataclasses.replace(LossWeights.from_config(model.cfg),
                                  slots_only=cfg.text_slots_only)
    return make_train_step(model, tx, trainable=cfg.trainable, weights=weights, mesh=mesh)


def load_trained(cfg: TrainConfig, ckpt_dir: str | Path):
    """The model saved in ``<ckpt_dir>/ckpt.npz`` by a run of ``cfg`` (for evaluation).

    The prompt length L comes from the checkpoint's meta, so no dataset is read.

    Raises:
      FileNotFoundError: no checkpoint; checkpoint.CheckpointError: written for another
        config or model.
    """
    meta = checkpoint.read_meta(ckpt_dir)
    if meta.get("config") != cfg.name or "prompt_len" not in meta:
        raise checkpoint.CheckpointError(
            f"{Path(ckpt_dir) / checkpoint.CKPT_NAME}: written by train config "
            f"{meta.get('config')!r}, not {cfg.name!r}")
    _, template = make_run_step(cfg, int(meta["prompt_len"]))
    state, _ = checkpoint.restore(ckpt_dir, template)
    return state.model()


def _resume(ckpt_dir, state, fp: str, progress: dict) -> tuple[object, dict]:
    """The state and progress saved in ``ckpt_dir`` when it holds a checkpoint, else the
    given ones.

    Raises:
      checkpoint.CheckpointError: the checkpoint was written under another fingerprint
        (another config or dataset).
    """
    if not checkpoint.exists(ckpt_dir):
        return state, progress
    state, meta = checkpoint.restore(ckpt_dir, state)
    if meta.get("fingerprint") != fp:
        raise checkpoint.CheckpointError(
            f"{Path(ckpt_dir) / checkpoint.CKPT_NAME}: written by another config or dataset "
            f"(fingerprint {meta.get('fingerprint')}, this run {fp}); delete it or pick "
            "another --out")
    return state, meta["progress"]


# Fields added after checkpoints existed: hashed only when set off their default, so a run
# saved before a field existed still resumes (its trajectory did not depend on it).
_LATER_FIELDS = ("mask_answer_frac", "prompt_noise_frac", "prompt_noise_low",
                 "prompt_noise_high", "prompt_noise_mode", "visual_prompt")


def _fingerprint_fields(cfg: TrainConfig, skip: tuple[str, ...]) -> dict:
    defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)}
    return {k: v for k, v in dataclasses.asdict(cfg).items() if k not in skip
            and not (k in _LATER_FIELDS and v == defaults[k])}


def fingerprint(cfg: TrainConfig, raw: list[loader.Batch]) -> str:
    """Hash of what decides a run's trajectory: the config (every field but ``doc`` and
    ``ckpt_every``) and the samples (question and answer texts, in batch order). A checkpoint
    is resumed only under the same fingerprint.
    """
    qa = [[str(q), str(a)] for b in raw
          for q, a, v in zip(b.question, b.answer, b.valid, strict=True) if v]
    fields = _fingerprint_fields(cfg, ("doc", "ckpt_every"))
    blob = json.dumps([fields, qa], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def run(cfg: TrainConfig, data_root: str | Path, log=None, ckpt_dir: str | Path | None = None
        ) -> tuple[dict, object]:
    """Trains ``cfg`` on a dataset folder and scores exact answers on the training samples.

    Args:
      cfg: TrainConfig.
      data_root: folder written by ``data.generate.generate``.
      log: optional callable taking one ``{"step", "time_s", terms...}`` dict per logged step
        (on resume only the steps run now).
      ckpt_dir: optional folder for ``ckpt.npz``; saved every ``cfg.ckpt_every`` steps and at
        the end, resumed from when present.

    Returns:
      ``(summary, model)``: summary holds ``config``, ``params``, ``samples``, ``steps``,
      ``stopped_early``, ``history`` (logged terms), ``first``/``last`` terms, ``exact_rate``
      (greedy constrained decoding vs ground-truth text), up to 5 ``wrong`` (truth, decoded)
      pairs, ``distinct_answers``, ``resumed_from`` (step, 0 for a fresh run), ``train_s``
      (this process: loading included), ``eval_s``.

    Raises:
      checkpoint.CheckpointError: ``ckpt_dir`` holds a checkpoint of another config or dataset
        (delete it or pick another folder).
    """
    if cfg.augment().on or not cfg.visual_prompt:
        raise ValueError(f"train config {cfg.name!r}: augmentation and visual_prompt=False "
                         "need the streamed run (stream=True, loop.train)")
    t0 = time.perf_counter()
    raw, L = load_samples(data_root, cfg)
    step, state = make_run_step(cfg, L)
    batches = [batch_from_loader(b, L) for b in raw]
    params = sum(int(x.size) for x in jax.tree_util.tree_leaves(
        nnx.state(state.model(), nnx.Param)))
    fp = fingerprint(cfg, raw)
    progress = {"history": [], "first": None, "streak": 0, "last": {}, "done": False}
    if ckpt_dir is not None:
        state, progress = _resume(ckpt_dir, state, fp, progress)
    resumed = int(state.step)

    def save():
        if ckpt_dir is not None:
            checkpoint.save(ckpt_dir, state, {"fingerprint": fp, "progress": progress,
                                              "config": cfg.name, "prompt_len": L})

    terms = progress["last"]
    todo = 0 if progress["done"] else cfg.steps - resumed
    for batch in itertools.islice(itertools.cycle(batches), resumed % len(batches),
                                  resumed % len(batches) + todo):
        state, terms = step(state, batch)
        terms = {k: float(v) for k, v in terms.items()}
        if progress["first"] is None:
            progress["first"] = terms
        n = int(state.step)
        progress["streak"] = progress["streak"] + 1 if terms["exact"] == 1.0 else 0
        progress["done"] = cfg.stop_when_exact and progress["streak"] == 2 * len(batches)
        progress["last"] = terms
        if n % cfg.log_every == 0 or progress["done"] or n == cfg.steps:
            rec = {"step": n, "time_s": round(time.perf_counter() - t0, 2), **terms}
            progress["history"].append(rec)
            if log is not None:
                log(rec)
        if progress["done"] or n == cfg.steps or n % cfg.ckpt_every == 0:
            save()
        if progress["done"]:
            break
    t1 = time.perf_counter()
    trained = state.model()
    answers = [str(a) for b in raw for a, v in zip(b.answer, b.valid, strict=True) if v]
    texts, hits = exact_answers(trained, batches, answers)
    summary = {
        "config": cfg.name, "model": cfg.model, "params": params, "samples": int(hits.size),
        "level": cfg.level, "steps": int(state.step),
        "stopped_early": int(state.step) < cfg.steps, "first": progress["first"],
        "last": terms, "history": progress["history"], "resumed_from": resumed,
        "exact_rate": float(hits.mean()),
        "wrong": [[a, t] for a, t, h in zip(answers, texts, hits, strict=True) if not h][:5],
        "distinct_answers": len(set(answers)), "train_s": round(t1 - t0, 2),
        "eval_s": round(time.perf_counter() - t1, 2)}
    return summary, trained


# -- training over a whole dataset (streamed), validated on held-out objects ------------------

METRICS_NAME = "metrics.jsonl"
BEST_DIR = "best"


def load_checkpoint_model(ckpt_dir: str | Path):
    """The VLA saved in ``<ckpt_dir>/ckpt.npz`` by ``train``, rebuilt from that file alone.

    The checkpoint's meta holds the full train config, the model config (overrides and
    prompt length applied) and the data it was trained on (``read_meta(ckpt_dir)["data"]``),
    so neither a config name nor the dataset is needed. Works for the last (``<out>``) and the
    best (``<out>/best``) checkpoint.

    Returns:
      the ``VLA`` (nnx module; ``make_policy_fn(model)`` gives the eval policy).

    Raises:
      FileNotFoundError: no ``ckpt.npz`` in ``ckpt_dir``.
      checkpoint.CheckpointError: a file without a model config (written by ``run``: use
        ``load_trained(cfg, dir)``), or arrays of another model.
    """
    path = Path(ckpt_dir) / checkpoint.CKPT_NAME
    meta = checkpoint.read_meta(ckpt_dir)
    if "model_config" not in meta or "train_config" not in meta:
        raise checkpoint.CheckpointError(
            f"{path}: no model config in its meta (written by loop.run for train config "
            f"{meta.get('config')!r}); load it with loop.load_trained(cfg, dir)")
    try:
        mcfg = mc.ModelConfig(**meta["model_config"])
        tcfg = TrainConfig.from_json(meta["train_config"])
    except (TypeError, ValueError) as e:
        raise checkpoint.CheckpointError(f"{path}: model/train config in its meta does not "
                                         f"fit this code ({e})") from e
    # the template's shapes alone (jax.eval_shape): no random init or optimiser state is
    # computed, only read from the file (a fresh process loads in 0.6 s instead of ~7 s on
    # this CPU, the same params: benchmarks/raw/ckpt_load_cpu_2026-12-24/)
    template = jax.eval_shape(lambda: make_run_step(
        dataclasses.replace(tcfg, init_from=""), mcfg.max_prompt_len,
        model=mcfg.create(jax.random.key(0)))[1])
    state, _ = checkpoint.restore(ckpt_dir, template)
    return state.model()


def trained_with_visual_prompt(ckpt_dir: str | Path) -> bool:
    """Whether the model in ``<ckpt_dir>/ckpt.npz`` was trained on images with the crayons
    drawn (``TrainConfig.visual_prompt``, saved as ``meta["train_config"]["visual_prompt"]``);
    True for checkpoints written before the field existed. An evaluator feeds a model with
    False the clean render (the question text as usual).

    Raises:
      FileNotFoundError: no checkpoint.
    """
    return bool(checkpoint.read_meta(ckpt_dir).get("train_config", {}).get("visual_prompt",
                                                                            True))


def _stream_fingerprint(cfg: TrainConfig, stream: loader.ShardStream, val: tuple) -> str:
    fields = _fingerprint_fields(cfg, ("doc", "ckpt_every", "val_every", "max_minutes",
                                       "log_every"))
    shards = [[p.name, n] for p, n in zip(stream.ds.shards, stream.ds.counts, strict=True)]
    blob = json.dumps([fields, shards, list(val)], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _write_jsonl(path: Path, records: list[dict]) -> None:
    fileio.write_bytes(path, "".join(json.dumps(r) + "\n" for r in records).encode())


def train(cfg: TrainConfig, data_root: str | Path, out_dir: str | Path, log=None,
          val_ids: tuple[str, ...] | None = None) -> tuple[dict, object]:
    """Trains ``cfg`` over a dataset folder, validating on held-out train-split objects.

    Training samples: split ``train`` minus ``loader.val_objects()``, streamed shard by shard
    (``loader.ShardStream``, prefetched in a thread), batches in a seeded order that a
    resumed run reproduces. Every ``cfg.val_every`` steps and at the end the eval policy
    (``make_policy_fn``) decodes ``cfg.val_samples`` validation samples and as many training
    samples at level ``cfg.val_level`` and scores them (``accuracy``: contact within 5 px,
    each direction within 15 deg).

    Data parallel over every visible device (``step.data_mesh``): params replicated, each
    batch split over the devices, so the same call runs on 1 or N devices (``batch_size``
    must divide by N).

    Files under ``out_dir``: ``ckpt.npz`` (last; every ``cfg.ckpt_every`` steps, at the end,
    on Ctrl-C and at the ``max_minutes`` cap), ``best/ckpt.npz`` (highest validation
    ``all_acc``), ``metrics.jsonl`` (one record per logged step: losses, lr, time; with
    ``val_*`` / ``trainacc_*`` fields at validations). The same call on the same folder goes
    on from ``ckpt.npz``: same batches, same result as one uninterrupted run; a checkpoint of
    another config or dataset is refused.

    Args:
      cfg: TrainConfig (``stream=True`` configs); data_root: ``data.generate`` output.
      out_dir: run folder (created).
      log: optional callable taking each metrics record.
      val_ids: validation object ids (default ``loader.val_objects()``: held-out objects
        of the committed split file's train split).

    Returns:
      ``(summary, model)``; the summary (also what ``experiments/train.py`` writes) holds
      the config (``visual_prompt`` and ``augment`` spelled out), data (root, data config,
      samples, objects, val objects, levels), steps,
      train wall time, first/last terms, final ``val`` and ``train_acc`` accuracy, best
      validation and whether the run was interrupted or hit the time cap.
    """
    mesh = data_mesh()
    if cfg.batch_size % mesh.size:
        raise ValueError(f"train config {cfg.name!r}: batch_size {cfg.batch_size} does not "
                         f"split over the {mesh.size} visible devices; pick a multiple of "
                         f"{mesh.size}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    val_ids = tuple(loader.val_objects() if val_ids is None else val_ids)
    stream = loader.ShardStream(data_root, cfg.batch_size, level=cfg.level, split="train",
                                exclude=val_ids, seed=cfg.seed, augment=cfg.augment(),
                                visual_prompt=cfg.visual_prompt)
    val_stream = loader.ShardStream(data_root, cfg.batch_size, level=cfg.val_level,
                                    split="train", include=val_ids, seed=cfg.seed,
                                    drop_remainder=False, visual_prompt=cfg.visual_prompt)
    tr_eval = loader.ShardStream(data_root, cfg.batch_size, level=cfg.val_level,
                                 split="train", exclude=val_ids, seed=cfg.seed + 1,
                                 drop_remainder=False, visual_prompt=cfg.visual_prompt)
    L = get_tokenizer().max_prompt_len()
    init = load_checkpoint_model(cfg.init_from) if cfg.init_from else None
    if init is not None:
        want = dataclasses.replace(cfg.model_config(), max_prompt_len=L)
        init = want.load(nnx.state(init, nnx.Param), missing_ok=mc.TRAIN_ADAPTERS,
                         key=jax.random.key(cfg.seed))
    step, state = make_run_step(cfg, L, model=init, mesh=mesh)
    mcfg = state.model().cfg
    fp = _stream_fingerprint(cfg, stream, val_ids)
    data_cfg_path = Path(data_root) / "config.json"
    data_info = {
        "root": str(data_root),
        "data_config": json.loads(data_cfg_path.read_text()).get("name")
        if data_cfg_path.is_file() else None,
        "train_samples": len(stream), "train_objects": len(stream.objects),
        "val_samples_available": len(val_stream), "val_objects": list(val_stream.objects),
        "level": cfg.level, "val_level": cfg.val_level, "shards": len(stream.ds.shards)}
    progress = {"history": [], "first": None, "last": {}, "train_s": 0.0, "best": None,
                "val": None, "train_acc": None}
    state, progress = _resume(out, state, fp, progress)
    state = put_global(state, replicated(mesh))  # restored leaves sit on one device
    resumed = int(host(state.step))
    # several processes read the checkpoint each from its own path: it must be one folder
    check_same(resumed, f"the step resumed from {out} (every process needs the same run "
               "folder: put --out on a filesystem all hosts share)")
    metrics_path = out / METRICS_NAME
    # several processes (jax.distributed, one per host): all compute, process 0 writes
    writer = jax.process_index() == 0
    if writer:
        _write_jsonl(metrics_path, progress["history"])  # drop records after the checkpoint

    def local(st):
        """The state with this process's copy of every leaf (for decoding and saving)."""
        return st if jax.process_count() == 1 else host_tree(st)

    def save(folder) -> None:
        if writer:
            checkpoint.save(folder, local(state), meta())

    def meta():
        return {"fingerprint": fp, "progress": progress, "config": cfg.name, "prompt_len": L,
                "train_config": dataclasses.asdict(cfg),
                "model_config": dataclasses.asdict(mcfg), "data": data_info}

    val_batches = val_stream.take(cfg.val_samples)
    tr_batches = tr_eval.take(cfg.val_samples)
    score = make_scorer(local(state).model())
    sched = schedule(cfg)
    t0 = time.perf_counter()
    spent = lambda: progress["train_s"] + time.perf_counter() - t0  # noqa: E731
    stopped = None
    terms = progress["last"]

    def validate(n: int, rec: dict) -> None:
        model = local(state).model()
        v, a = score(model, val_batches), score(model, tr_batches)
        rec.update({f"val_{k}": x for k, x in v.items()})
        rec.update({f"trainacc_{k}": x for k, x in a.items()})
        progress["val"], progress["train_acc"] = v, a
        best = progress["best"]
        if best is None or v["all_acc"] > best["all_acc"]:
            progress["best"] = {"step": n, **v}
            save(out / BEST_DIR)

    batches = loader.prefetch(((b, shard_batch(batch_from_loader(b, L), mesh)) for b in
                               stream.batches(start=resumed, stop=cfg.steps)), size=3)
    try:
        for _, tb in batches:
            state, terms = step(state, tb)
            n = int(host(state.step))
            last = n == cfg.steps
            # the wall-time cap as process 0 sees it (processes stop at the same step)
            over = bool(from_writer(cfg.max_minutes > 0 and spent() >= 60 * cfg.max_minutes))
            if n % cfg.log_every == 0 or last or over or (cfg.val_every
                                                          and n % cfg.val_every == 0):
                terms = {k: float(host(v)) for k, v in terms.items()}
                if progress["first"] is None:
                    progress["first"] = terms
                progress["last"] = terms
                rec = {"step": n, "epoch": round(n / stream.batches_per_epoch, 3),
                       "lr": float(sched(n)), "time_s": round(spent(), 2), **terms}
                if (cfg.val_every and n % cfg.val_every == 0) or last or over:
                    validate(n, rec)
                progress["history"].append(rec)
                if writer:
                    with open(metrics_path, "a") as f:
                        f.write(json.dumps(rec) + "\n")
                if log is not None:
                    log(rec)
            if last or over or n % cfg.ckpt_every == 0:
                progress["train_s"], t0 = spent(), time.perf_counter()
                save(out)
            if over and not last:
                stopped = "max_minutes"
                break
    except KeyboardInterrupt:
        stopped = "interrupted"
        progress["train_s"], t0 = spent(), time.perf_counter()
        save(out)
    finally:
        batches.close()
    n_done = int(host(state.step))
    summary = {
        "config": cfg.name, "model": cfg.model, "model_config": dataclasses.asdict(mcfg),
        "devices": mesh.size, "visual_prompt": cfg.visual_prompt,
        "augment": dataclasses.asdict(cfg.augment()),
        "params": sum(int(x.size) for x in jax.tree_util.tree_leaves(
            nnx.state(local(state).model(), nnx.Param))),
        "data": data_info, "steps": n_done, "target_steps": cfg.steps,
        "resumed_from": resumed, "stopped": stopped, "processes": jax.process_count(),
        "epochs": round(n_done / stream.batches_per_epoch, 3),
        "train_s": round(progress["train_s"], 2), "first": progress["first"],
        # a step between two logged ones leaves its terms on the device (Ctrl-C there)
        "last": None if terms is None else {k: float(host(v)) for k, v in terms.items()},
        "val": progress["val"], "train_acc": progress["train_acc"], "best": progress["best"],
        "checkpoint": str(out / checkpoint.CKPT_NAME),
        "best_checkpoint": str(out / BEST_DIR / checkpoint.CKPT_NAME)}
    return summary, local(state).model()
