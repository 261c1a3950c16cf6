"""Training run: samples from a dataset folder -> steps -> exact-answer rate (no checkpoints)."""

from __future__ import annotations

import dataclasses
import itertools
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


def run(cfg: TrainConfig, data_root: str | Path, log=None) -> tuple[dict, object]:
    """Trains ``cfg`` on a dataset folder and scores exact answers on the training samples.

    Args:
      cfg: TrainConfig.
      data_root: folder written by ``data.generate.generate``.
      log: optional callable taking one ``{"step", "time_s", terms...}`` dict per logged step.

    Returns:
      ``(summary, model)``: summary holds ``config``, ``params``, ``samples``, ``steps``,
      ``stopped_early``, ``history`` (logged terms), ``first``/``last`` terms, ``exact_rate``
      (greedy constrained decoding vs ground-truth text), up to 5 ``wrong`` (truth, decoded)
      pairs, ``distinct_answers``, ``train_s`` (loading included), ``eval_s``.
    """
    t0 = time.perf_counter()
    raw, L = load_samples(data_root, cfg)
    mcfg = cfg.model_config()
    mcfg = dataclasses.replace(mcfg, max_prompt_len=L)
    batches = [batch_from_loader(b, mcfg.max_prompt_len) for b in raw]
    model = mcfg.create(jax.random.key(cfg.seed))
    params = sum(int(x.size) for x in jax.tree_util.tree_leaves(nnx.state(model, nnx.Param)))
    sched = optax.warmup_cosine_decay_schedule(0.0, cfg.lr, cfg.warmup, cfg.steps,
                                               cfg.lr * cfg.end_lr_frac)
    step, state = make_train_step(model, optax.adam(sched), trainable=cfg.trainable,
                                  weights=LossWeights.from_config(mcfg))
    history, first, streak, terms = [], None, 0, {}
    for batch in itertools.islice(itertools.cycle(batches), cfg.steps):
        state, terms = step(state, batch)
        if first is None:
            first = {k: float(v) for k, v in terms.items()}
        n = int(state.step)
        streak = streak + 1 if float(terms["exact"]) == 1.0 else 0
        done = cfg.stop_when_exact and streak == 2 * len(batches)
        if n % cfg.log_every == 0 or done or n == cfg.steps:
            rec = {"step": n, "time_s": round(time.perf_counter() - t0, 2),
                   **{k: float(v) for k, v in terms.items()}}
            history.append(rec)
            if log is not None:
                log(rec)
        if done:
            break
    t1 = time.perf_counter()
    trained = state.model()
    answers = [str(a) for b in raw for a, v in zip(b["answer"], b["valid"], strict=True) if v]
    texts, hits = exact_answers(trained, batches, answers)
    summary = {
        "config": cfg.name, "model": mcfg.name, "params": params, "samples": int(hits.size),
        "level": cfg.level, "steps": int(state.step),
        "stopped_early": int(state.step) < cfg.steps, "first": first,
        "last": {k: float(v) for k, v in terms.items()}, "history": history,
        "exact_rate": float(hits.mean()),
        "wrong": [[a, t] for a, t, h in zip(answers, texts, hits, strict=True) if not h][:5],
        "distinct_answers": len(set(answers)), "train_s": round(t1 - t0, 2),
        "eval_s": round(time.perf_counter() - t1, 2)}
    return summary, trained
