"""Best-of-8 answers, jump-forward vs stepwise, on the level-(d) views of 8 `large` objects
(the same groups as decoder_stepwise_cpu_2026-12-24/decoder_answers_equal.py), same key.

Run from the repository root (cpu-2core):
  MUJOCO_GL=egl python benchmarks/raw/best_of_n_stepwise_cpu_2026-12-24/best_of_answers_equal.py
"""

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax.eval import harness, trialset
from crayon_jax.model.policy import make_best_of_n_fn
from crayon_jax.model.tokenizer import get_tokenizer
from crayon_jax.train import loop
from crayon_jax.types import Observation

IDS = ("7236", "100432", "45146", "9748", "10040", "20453", "1343", "991")
m = loop.load_checkpoint_model("runs/train_cpu_copy_d_more_s2")
jump, step = make_best_of_n_fn(m, 8), make_best_of_n_fn(m, 8, stepwise=True)
tok, L = get_tokenizer(), m.cfg.max_prompt_len
n_all = n_eq = 0
worst = 0.0
for g in trialset.load(".trialset_large"):
    if str(g.object_id) not in IDS:
        continue
    view = harness.make_view(g, harness.render_group(harness.scene_of(g, "mjcf_assets"), g), "d")
    tokens, mask = tok.encode_prompts(view.question, L)
    obs = Observation(image=jnp.asarray(view.image), tokens=jnp.asarray(tokens),
                      token_mask=jnp.asarray(mask))
    key = jax.random.key(g.index)
    (a, lla), (b, llb) = jump(obs, key), step(obs, key)
    eq = np.all(np.asarray(a.answer_tokens) == np.asarray(b.answer_tokens), axis=1)
    worst = max(worst, float(np.max(np.abs(np.asarray(lla) - np.asarray(llb)))))
    n_all += len(eq)
    n_eq += int(eq.sum())
    print(g.object_id, len(eq), int(eq.sum()), flush=True)
print("kept answers equal", n_eq, "of", n_all, "; max |loglik jump - stepwise| over all 8",
      f"candidates: {worst:.2e}")
