"""Greedy VLA decoding, jump-forward vs stepwise: compile and run time of one batch of 64.

Run from the repository root (cpu-2core):
  python benchmarks/raw/decoder_stepwise_cpu_2026-12-24/decoder_compile.py
"""

import time

import jax
import jax.numpy as jnp

from crayon_jax.model.policy import make_policy_fn, trim_prompt
from crayon_jax.train import loop
from crayon_jax.types import Observation

m = loop.load_checkpoint_model("runs/train_cpu_copy_d_more_s2")
B, H, L = 64, 336, m.cfg.max_prompt_len
obs = Observation(image=jnp.zeros((B, H, H, 3), jnp.uint8), tokens=jnp.ones((B, L), jnp.int32),
                  token_mask=jnp.ones((B, L), bool))
for name, fn in (("jump", make_policy_fn(m)), ("stepwise", make_policy_fn(m, stepwise=True))):
    o = trim_prompt(obs)
    t = time.perf_counter()
    c = fn.jitted.lower(fn.state, o).compile()
    tc = time.perf_counter() - t
    runs = []
    for _ in range(2):
        t = time.perf_counter()
        jax.block_until_ready(c(fn.state, o))
        runs.append(round(time.perf_counter() - t, 2))
    print(name, "compile", round(tc, 1), "s; run", *runs, "s")
