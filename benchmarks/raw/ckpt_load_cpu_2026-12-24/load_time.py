"""Loading a checkpoint's VLA in a fresh process: the template built eagerly (random init and
optimiser state computed, then overwritten: the code before 2026-12-24 session 26) against
``jax.eval_shape`` of it (``loop.load_checkpoint_model`` now); the two models' params compared.

Run from the repository root (cpu-2core):
  python benchmarks/raw/ckpt_load_cpu_2026-12-24/load_time.py
"""

import subprocess
import sys

CKPT = "runs/train_cpu_copy_d_more_s2"
EAGER = f"""
import dataclasses, time, jax, numpy as np
from flax import nnx
from crayon_jax.train import loop, checkpoint
from crayon_jax.train.config import TrainConfig
from crayon_jax.model import config as mc
meta = checkpoint.read_meta("{CKPT}")
t = time.perf_counter()
mcfg = mc.ModelConfig(**meta["model_config"]); tcfg = TrainConfig.from_json(meta["train_config"])
_, tpl = loop.make_run_step(dataclasses.replace(tcfg, init_from=""), mcfg.max_prompt_len,
                            model=mcfg.create(jax.random.key(0)))
m = checkpoint.restore("{CKPT}", tpl)[0].model()
jax.block_until_ready(jax.tree_util.tree_leaves(nnx.state(m)))
print("eager template: load", round(time.perf_counter() - t, 2), "s")
leaves = jax.tree_util.tree_leaves(nnx.state(m))
np.savez("/tmp/ckpt_load_eager.npz", *[np.asarray(x) for x in leaves])
"""
ABSTRACT = f"""
import time, jax, numpy as np
from flax import nnx
from crayon_jax.train import loop
t = time.perf_counter()
m = loop.load_checkpoint_model("{CKPT}")
jax.block_until_ready(jax.tree_util.tree_leaves(nnx.state(m)))
print("eval_shape template (load_checkpoint_model): load", round(time.perf_counter() - t, 2), "s")
a = np.load("/tmp/ckpt_load_eager.npz")
b = [np.asarray(x) for x in jax.tree_util.tree_leaves(nnx.state(m))]
same = [np.array_equal(a[f"arr_{{i}}"], x) and a[f"arr_{{i}}"].dtype == x.dtype
        for i, x in enumerate(b)]
print("params bitwise equal:", len(a.files) == len(b) and all(same))
"""
for code in (EAGER, ABSTRACT):
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    print(out.stdout.strip())
