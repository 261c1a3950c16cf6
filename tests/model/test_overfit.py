"""The tiny model memorises 64 debug-dataset samples to exact answer texts (end to end).

Samples come from the ``debug`` data config (fixture cabinet and chest, rendered, validated in
simulation) through ``data.loader.iterate_batches``; training is ``crayon_jax.train.step``;
checking decodes every sample with the jitted constrained policy and parses the text, so it
covers loader -> tokenizer -> model -> losses -> decoding -> parsing.
"""

import dataclasses
import itertools
import time

import jax
import numpy as np
import optax

from crayon_jax.data import loader
from crayon_jax.model import config as mc
from crayon_jax.model import decode
from crayon_jax.model.policy import make_policy_fn
from crayon_jax.model.tokenizer import get_tokenizer
from crayon_jax.prompts import templates
from crayon_jax.train.step import LossWeights, batch_from_loader, make_train_step

N, MINIBATCH, MAX_STEPS, LR = 64, 16, 300, 1e-2
# Level (a): the shortest prompt (73 tokens, half of level (d)'s 163), and its contact pixel
# already tells the samples apart, so memorising needs no image detail.
LEVEL = "a"
# Stage 1 (the base, trained from scratch): no LoRA/prompt adapters, which would start at zero
# and cost ~30 % of the CPU step (they are tested in test_vla.py). Exact memorisation needs
# the text loss to dominate: the auxiliary terms act on expected directions and shift
# near-tied neighbouring bins; they stay on (small) to keep their path in the program.
CFG = dataclasses.replace(mc.get_config("tiny"), lora_rank=0, adapter_len=0, w_text=1.0,
                          w_proj=0.02, w_ortho=0.02)


def test_tiny_overfits_64_debug_samples(debug_dataset_64):
    root, _ = debug_dataset_64
    t0 = time.perf_counter()
    raw = list(itertools.islice(
        loader.iterate_batches(root, MINIBATCH, level=LEVEL, shuffle=True, seed=0,
                               drop_remainder=True), N // MINIBATCH))
    assert sum(int(b["valid"].sum()) for b in raw) == N
    want = [str(a) for b in raw for a in b["answer"]]
    assert len(set(want)) == N  # 64 distinct samples, not repeats
    L = max(len(get_tokenizer().prompt_ids(str(q))) for b in raw for q in b["question"])
    cfg = dataclasses.replace(CFG, max_prompt_len=L)
    batches = [batch_from_loader(b, cfg.max_prompt_len) for b in raw]

    tx = optax.adam(optax.warmup_cosine_decay_schedule(0.0, LR, 20, MAX_STEPS, LR * 0.05))
    step, state = make_train_step(cfg.create(jax.random.key(0)), tx,
                                  weights=LossWeights.from_config(cfg), trainable=mc.TRAIN_ALL)
    first = None
    streak = 0  # minibatches in a row whose every answer was right under teacher forcing
    for batch in itertools.islice(itertools.cycle(batches), MAX_STEPS):
        state, terms = step(state, batch)
        if first is None:
            first = {k: float(v) for k, v in terms.items()}
        streak = streak + 1 if float(terms["exact"]) == 1.0 else 0
        # Two whole epochs exact: stop early (one epoch, seen by changing params, once left
        # a near-tied bin that flipped in decoding).
        if streak == 2 * len(batches):
            break
    train_s = time.perf_counter() - t0

    # Greedy constrained decoding of every sample from its prompt alone.
    policy = make_policy_fn(state.model())
    got = []
    for batch in batches:
        got += decode.answer_texts(policy(batch.observation()).answer_tokens)
    for t in got:
        templates.parse_answer(t)
    wrong = [(w, g) for w, g in zip(want, got, strict=True) if w != g]
    assert not wrong, (f"{len(wrong)}/{N} wrong after {int(state.step)} steps ({train_s:.0f} s), "
                       f"e.g. {wrong[0]}; last terms {terms}")
    # It learned (from chance), and every logged term stayed finite.
    assert first["exact"] == 0.0 and float(terms["text"]) < 0.1 * first["text"]
    assert all(np.isfinite(float(v)) for v in terms.values())
