"""``make_policy_fn``: a jitted batch function Observation -> PosePrediction."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
from flax import nnx

from crayon_jax.model import decode
from crayon_jax.model.config import ModelConfig
from crayon_jax.types import Observation, PosePrediction


def merge_lora(model):
    """The same model with every LoRA folded into its kernel, for inference.

    ``W' = W + (alpha / r) A B`` in float32, then a model of ``lora_rank = 0`` (no low-rank
    matmuls at run time). The function is the same up to rounding (bitwise the same while
    every ``lora_b`` is still zero). Prompt adapters are kept.

    Args:
      model: ``VLA``.

    Returns:
      a ``VLA`` of ``dataclasses.replace(model.cfg, lora_rank=0)``.
    """
    cfg = model.cfg
    if not cfg.lora_rank:
        return model
    flat = dict(nnx.to_flat_state(nnx.state(model, nnx.Param)))
    scale = cfg.lora_alpha / cfg.lora_rank
    out = {}
    for path, var in flat.items():
        if path[-1] in ("lora_a", "lora_b"):
            continue
        if path[-1] == "kernel" and path[:-1] + ("lora_a",) in flat:
            a = flat[path[:-1] + ("lora_a",)].get_value()
            b = flat[path[:-1] + ("lora_b",)].get_value()
            var = var.replace(var.get_value() + scale * (a @ b))
        out[path] = var
    merged = dataclasses.replace(cfg, lora_rank=0)
    return merged.load(nnx.from_flat_state(list(out.items())))


def make_policy_fn(model, cfg: ModelConfig | None = None, *, stepwise: bool = False,
                   fold_lora: bool = True) -> Callable[[Observation], PosePrediction]:
    """Builds the policy: constrained greedy decoding of the whole answer, then parsing.

    The model is split once (graphdef + state) and the state is passed to a plain
    ``jax.jit`` as an argument (not closed over), so weights are not baked into the program
    (STYLE.md §7.5). Compiles once per batch shape.

    Args:
      model: ``VLA``.
      cfg: its ModelConfig (defaults to ``model.cfg``); kept for the factory signature.
      stepwise: decode one token per step (``decode_stepwise``) instead of jump-forward.
      fold_lora: decode with ``merge_lora(model)`` (no low-rank matmuls at run time).

    Returns:
      ``policy(obs) -> PosePrediction``; ``policy.jitted(state, obs)`` and ``policy.state``
      are exposed for lowering/benchmarks.
    """
    del cfg
    graphdef, state = nnx.split(merge_lora(model) if fold_lora else model)
    dec = decode.decode_stepwise if stepwise else decode.decode_jump

    @jax.jit
    def jitted(state, obs: Observation) -> PosePrediction:
        m = nnx.merge(graphdef, state)
        return decode.prediction_from_ids(dec(m, obs))

    def policy(obs: Observation) -> PosePrediction:
        return jitted(state, obs)

    policy.jitted = jitted
    policy.state = state
    return policy
