"""The tiny model memorises a handful of samples to exact answer texts (end to end).

Samples are synthesised here (plain-colour images with prompts drawn by
``prompts.draw.draw_prompt``, texts from ``prompts.text``) until the ``debug`` dataset of
``crayon_jax/data`` is on main. Training uses the full loss (0.4 L_T + 0.3 L_P + 0.3 L_O);
checking uses the jitted constrained policy, so it covers tokenizer -> model -> losses ->
decoding -> parsing.
"""

import dataclasses

import jax
import numpy as np
import optax
import pytest
from flax import nnx
from train_util import make_batch, make_train_step, synth_samples

from crayon_jax.model import config as mc
from crayon_jax.model import decode
from crayon_jax.model.policy import make_policy_fn
from crayon_jax.prompts import templates
from crayon_jax.types import Observation

# A wider LM than the bare preset memorises faster per CPU second. Exact memorisation needs
# the text loss to dominate: the auxiliary terms act on expected directions and, at the paper's
# 0.3 weights, shift near-tied neighbouring bins; they stay on (small) to cover their path.
CFG = dataclasses.replace(mc.get_config("tiny"), lm_dim=128, lm_heads=4, lm_mlp=512,
                          vit_dim=32, vit_heads=1, w_text=1.0, w_proj=0.02, w_ortho=0.02)


def _overfit(n: int, steps: int, minibatch: int, lr: float):
    samples = synth_samples(n, seed=0)
    full = make_batch(CFG, samples)
    batches = [jax.tree_util.tree_map(lambda a, i=i: a[i:i + minibatch], full)
               for i in range(0, n, minibatch)]
    model = CFG.create(jax.random.key(0))
    tx = optax.adam(optax.warmup_cosine_decay_schedule(0.0, lr, 20, steps))
    step, tr, fr, opt, graphdef = make_train_step(model, CFG, tx)
    for i in range(steps):
        tr, opt, terms = step(tr, fr, opt, batches[i % len(batches)])
    L = CFG.max_prompt_len
    obs = Observation(image=full.image, tokens=full.tokens[:, :L],
                      token_mask=full.token_mask[:, :L])
    pred = make_policy_fn(nnx.merge(graphdef, tr, fr))(obs)
    texts = decode.answer_texts(pred.answer_tokens)
    for t in texts:
        templates.parse_answer(t)
    return samples["answer"], texts, terms


def test_tiny_overfits_8_samples():
    want, got, terms = _overfit(8, steps=250, minibatch=8, lr=5e-3)
    assert got == want, [(w, g) for w, g in zip(want, got, strict=True) if w != g][:2]
    assert float(terms["text"]) < 0.02 and np.isfinite(float(terms["proj"]))


@pytest.mark.slow
def test_tiny_overfits_64_samples():
    want, got, _ = _overfit(64, steps=1500, minibatch=16, lr=3e-3)
    assert got == want, sum(w != g for w, g in zip(want, got, strict=True))
