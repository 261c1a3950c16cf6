"""The tiny model memorises 64 debug-dataset samples to exact answer texts (end to end).

Samples come from the ``debug`` data config (fixture cabinet and chest, rendered, validated in
simulation) through ``data.loader.iterate_batches``; training is the ``debug`` train config
(``crayon_jax/train/config.py``: tiny without adapters, level (a), 16-sample steps, Adam 1e-2
with warm-up and cosine decay, stop after two exact epochs, at most 300 steps); checking
decodes every sample with the jitted constrained policy, parses the text and compares it with
the ground truth. So it covers loader -> tokenizer -> model -> losses -> decoding -> parsing.
"""

import math

import pytest

from crayon_jax.train import loop
from crayon_jax.train.config import get_config


@pytest.mark.slow  # the default suite memorises 16 samples in notebooks/04 (test_notebooks)
def test_tiny_overfits_64_debug_samples(debug_dataset_64):
    root, _ = debug_dataset_64
    cfg = get_config("debug")
    s, _ = loop.run(cfg, root)
    assert s["samples"] == s["distinct_answers"] == cfg.n_samples == 64  # no repeats
    assert s["exact_rate"] == 1.0, (f"{s['exact_rate']:.3f} exact after {s['steps']} steps "
                                    f"({s['train_s']:.0f} s), e.g. {s['wrong'][:1]}")
    # It learned from chance: nothing exact at the first step, L_T down 10x; terms finite.
    assert s["first"]["exact"] == 0.0 and s["last"]["text"] < 0.1 * s["first"]["text"]
    assert all(math.isfinite(v) for v in s["last"].values())
