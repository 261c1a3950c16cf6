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

from crayon_jax.data import loader
from crayon_jax.model import decode
from crayon_jax.model.policy import make_policy_fn
from crayon_jax.model.tokenizer import get_tokenizer
from crayon_jax.prompts import templates
from crayon_jax.train import checkpoint
from crayon_jax.train.config import TrainConfig
from crayon_jax.train.step import LossWeights, TrainBatch, batch_from_loader, make_train_step


def load_samples(root: str | Path, cfg: TrainConfig) -> tuple[list[dict], int]:
    """The first ``cfg.n_samples`` samples (all if 0) as loader dicts of ``cfg.batch_size``.

    Returns:
      the loader batches (a last partial one padded, ``valid`` False) and the prompt length L
      that fits all their prompts.
    """
    its = loader.iterate_batches(root, cfg.batch_size, level=cfg.level, shuffle=True,
                                 seed=cfg.seed)
    n_batches = -(-cfg.n_samples // cfg.batch_size) if cfg.n_samples else None
    raw = list(itertools.islice(its, n_batches))
    if cfg.n_samples and sum(int(b["valid"].sum()) for b in raw) < cfg.n_samples:
        raise ValueError(f"{root}: fewer than n_samples={cfg.n_samples} samples")
    tok = get_tokenizer()
    L = max(len(tok.prompt_ids(str(q))) for b in raw for q in b["question"])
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


def make_run_step(cfg: TrainConfig, prompt_len: int):
    """The jitted step and initial TrainState of ``cfg`` (model from ``cfg.seed``, Adam on the
    warm-up + cosine schedule, loss weights and freeze filter of the config).

    Args:
      cfg: TrainConfig; prompt_len: L, the model's ``max_prompt_len``.

    Returns:
      ``(step, state)`` as ``step.make_train_step`` returns them.
    """
    mcfg = dataclasses.replace(cfg.model_config(), max_prompt_len=prompt_len)
    model = mcfg.create(jax.random.key(cfg.seed))
    sched = optax.warmup_cosine_decay_schedule(0.0, cfg.lr, cfg.warmup, cfg.steps,
                                               cfg.lr * cfg.end_lr_frac)
    return make_train_step(model, optax.adam(sched), trainable=cfg.trainable,
                           weights=LossWeights.from_config(mcfg))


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


def fingerprint(cfg: TrainConfig, raw: list[dict]) -> str:
    """Hash of what decides a run's trajectory: the config (every field but ``doc`` and
    ``ckpt_every``) and the samples (question and answer texts, in batch order). A checkpoint
    is resumed only under the same fingerprint.
    """
    qa = [[str(q), str(a)] for b in raw
          for q, a, v in zip(b["question"], b["answer"], b["valid"], strict=True) if v]
    fields = {k: v for k, v in dataclasses.asdict(cfg).items() if k not in ("doc", "ckpt_every")}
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
    t0 = time.perf_counter()
    raw, L = load_samples(data_root, cfg)
    step, state = make_run_step(cfg, L)
    batches = [batch_from_loader(b, L) for b in raw]
    params = sum(int(x.size) for x in jax.tree_util.tree_leaves(
        nnx.state(state.model(), nnx.Param)))
    fp = fingerprint(cfg, raw)
    progress = {"history": [], "first": None, "streak": 0, "last": {}, "done": False}
    if ckpt_dir is not None and checkpoint.exists(ckpt_dir):
        state, meta = checkpoint.restore(ckpt_dir, state)
        if meta.get("fingerprint") != fp:
            raise checkpoint.CheckpointError(
                f"{Path(ckpt_dir) / checkpoint.CKPT_NAME}: written by another config or "
                f"dataset (fingerprint {meta.get('fingerprint')}, this run {fp}); delete it or "
                "pick another --out")
        progress = meta["progress"]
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
    answers = [str(a) for b in raw for a, v in zip(b["answer"], b["valid"], strict=True) if v]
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
