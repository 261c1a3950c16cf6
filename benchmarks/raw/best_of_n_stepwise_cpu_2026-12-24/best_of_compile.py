"""Best-of-8, jump-forward vs stepwise (one prefill shared by the 8 candidates): compile and
run time of one batch of 64 observations (512 candidates), and whether the kept answers agree.

Run from the repository root (cpu-2core):
  python benchmarks/raw/best_of_n_stepwise_cpu_2026-12-24/best_of_compile.py
"""

import time

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax.model.policy import make_best_of_n_fn, trim_prompt
from crayon_jax.train import loop
from crayon_jax.types import Observation

m = loop.load_checkpoint_model("runs/train_cpu_copy_d_more_s2")
B, H, L = 64, 336, m.cfg.max_prompt_len
rng = np.random.default_rng(0)
obs = Observation(image=jnp.asarray(rng.integers(0, 256, (B, H, H, 3), np.uint8)),
                  tokens=jnp.ones((B, L), jnp.int32), token_mask=jnp.ones((B, L), bool))
key = jax.random.key(0)
kept = {}
for name, stepwise in (("jump", False), ("stepwise", True)):
    fn = make_best_of_n_fn(m, 8, stepwise=stepwise)
    o = trim_prompt(obs)
    t = time.perf_counter()
    c = fn.jitted.lower(fn.state, o, key).compile()
    tc = time.perf_counter() - t
    runs = []
    for _ in range(2):
        t = time.perf_counter()
        out = jax.block_until_ready(c(fn.state, o, key))
        runs.append(round(time.perf_counter() - t, 2))
    kept[name] = np.asarray(out[0].answer_tokens)
    print(name, "compile", round(tc, 1), "s; run", *runs, "s", flush=True)
same = (kept["jump"] == kept["stepwise"]).all(1)
print("kept answers equal:", int(same.sum()), "of", B)
