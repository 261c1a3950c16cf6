"""Policy throughput: constrained greedy decoding of the whole answer, per preset and batch.

Usage (one GPU): ``python benchmarks/bench_policy.py --plan "small:8192,1;base:256" --out o.jsonl``.
A plan item is ``preset[+option...]:batches``; options: ``step`` (stepwise decoder), ``nofold``
(keep the LoRA matmuls), ``einsum`` / ``xla`` / ``cudnn`` (``ModelConfig.attn_impl``; none
named = the config's, einsum), ``auto`` (the policy's default kernel: cudnn on a GPU),
``level<letters>`` (prompts of those levels only, e.g. ``levela``; default all four mixed),
``notrim`` (keep the batch's all-padding prompt columns; ``policy.trim_prompt``).
Prints one JSON line per (config, batch): predictions/s, compile seconds, median run seconds,
XLA memory estimate and the device's peak bytes so far. Random weights: decoding cost does
not depend on the weights (the answer length is fixed by the grammar).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax
import numpy as np
from _timing import compile_and_time_args, cost_of, tile_batch
from flax import nnx

from crayon_jax.model.config import get_config
from crayon_jax.model.layers import ATTN_IMPLS
from crayon_jax.model.policy import inference_attn, make_policy_fn, trim_prompt


def bench(item: str, batches, repeats: int, deadline: float, out):
    name, *opts = item.split("+")
    cfg = get_config(name)
    impl = [o for o in opts if o in ATTN_IMPLS]
    if impl:
        cfg = dataclasses.replace(cfg, attn_impl=impl[-1])
    stepwise = "step" in opts
    model = cfg.create(jax.random.key(0))
    n_params = sum(int(np.prod(v.get_value().shape))
                   for _, v in nnx.to_flat_state(nnx.state(model, nnx.Param)))
    # The variant's kernel as named (none named = the config's, einsum), or with the option
    # ``auto`` the policy's default choice (cudnn on a GPU).
    attn = "auto" if "auto" in opts else None
    policy = make_policy_fn(model, cfg, stepwise=stepwise, fold_lora="nofold" not in opts,
                            attn=attn)
    levels = next((o[5:] for o in opts if o.startswith("level")), "abcd")
    trim = "notrim" not in opts
    base_obs = cfg.fake_obs(64, levels=levels)
    if trim:
        base_obs = trim_prompt(base_obs)
    for b in batches:
        if time.time() > deadline:
            print(json.dumps({"variant": item, "batch": b, "skipped": "time budget"}), flush=True)
            continue
        obs = jax.block_until_ready(jax.device_put(tile_batch(base_obs, b)))
        args = (policy.state, obs)
        try:
            compiled, out_, compile_s, run_s = compile_and_time_args(policy.jitted, args, repeats)
            mem = compiled.memory_analysis()
        except Exception as e:  # OOM at large batch: record and stop growing
            print(json.dumps({"variant": item, "batch": b, "error": str(e)[:300]}), flush=True)
            break
        stats = jax.devices()[0].memory_stats() or {}
        rec = {
            "config": name, "variant": item, "attn_impl": inference_attn(cfg, attn),
            "fold_lora": "nofold" not in opts, "levels": levels, "trim": trim,
            "prompt_len": int(obs.tokens.shape[1]),
            # XLA's GPU cost analysis leaves out custom calls (cuDNN, cuBLAS) and was seen
            # to vary 100x with the batch: the estimate is kept for the CPU only.
            "gflop_per_pred": (round(cost_of(compiled).get("flops", 0.0) / b / 1e9, 3)
                               if jax.default_backend() == "cpu" else None),
            "params_M": round(n_params / 1e6, 2), "batch": b,
            "decoder": "stepwise" if stepwise else "jump",
            "predictions_per_s": round(b / run_s, 1), "run_s": round(run_s, 5),
            "compile_s": round(compile_s, 2),
            "xla_temp_GiB": round(getattr(mem, "temp_size_in_bytes", 0) / 2**30, 3),
            "xla_args_GiB": round(getattr(mem, "argument_size_in_bytes", 0) / 2**30, 3),
            "peak_GiB_so_far": round(stats.get("peak_bytes_in_use", 0) / 2**30, 2),
            "ok_fraction": float(np.mean(np.asarray(out_.ok))),
            "device": jax.devices()[0].device_kind,
        }
        print(json.dumps(rec), flush=True)
        out.write(json.dumps(rec) + "\n")
        out.flush()
        del compiled, out_, obs, args


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--plan", default="small:1,64,512,2048,8192;small+step:2048;base:1,128,512")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--budget_s", type=float, default=300.0)
    p.add_argument("--out", default="bench_policy.jsonl")
    a = p.parse_args()
    import flax

    print(json.dumps({"jax": jax.__version__, "flax": flax.__version__,
                      "devices": [d.device_kind for d in jax.devices()]}), flush=True)
    deadline = time.time() + a.budget_s
    with open(a.out, "w") as out:
        for item in a.plan.split(";"):
            name, bs = item.split(":")
            bench(name, [int(x) for x in bs.split(",")], a.repeats, deadline, out)


if __name__ == "__main__":
    main()
