"""``make_policy_fn``: a jitted batch function Observation -> PosePrediction."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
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


def trim_prompt(obs: Observation, multiple: int = 8) -> Observation:
    """Drops the leading prompt columns that are padding in every row of the batch.

    Prompts are left-padded (they all end in the last column) and RoPE positions count real
    tokens only (``vla.positions_from_mask``), so the cut changes no position and no attended
    key: the answer is the same, at the cost of the prompt the batch really has. The kept
    length is the batch's longest prompt rounded up to ``multiple`` (at most L), so batches
    of one prompt level share one compiled program.

    Args:
      obs: Observation with ``tokens`` / ``token_mask`` ``[B, L]`` (host or device arrays).
      multiple: the kept length is a multiple of this, or L.

    Returns:
      ``obs`` with ``tokens`` / ``token_mask`` ``[B, L']``, ``L' <= L``.
    """
    mask = np.asarray(obs.token_mask)
    L = mask.shape[1]
    longest = int(mask.sum(axis=1).max()) if mask.size else L
    keep = min(L, max(multiple, -(-longest // multiple) * multiple))
    if keep == L:
        return obs
    if mask[:, : L - keep].any():
        raise ValueError("trim_prompt: a prompt has real tokens before padding; encode prompts "
                         "left-padded (tokenizer.encode_prompts)")
    return obs.replace(tokens=obs.tokens[:, L - keep:], token_mask=obs.token_mask[:, L - keep:])


def inference_attn(cfg: ModelConfig, attn: str | None = "auto",
                   backend: str | None = None) -> str:
    """The attention kernel the policy decodes with.

    ``auto`` picks cuDNN flash attention (``cudnn``) on a GPU for bfloat16/float16 models (on
    an H100 it made the ``small`` policy 1.6x faster than ``einsum``, BENCHMARKS.md) and the
    config's own kernel elsewhere; None keeps the config's; any other value is used as given.

    Args:
      cfg: the model's ModelConfig; attn: ``auto``, None or a ``layers.ATTN_IMPLS`` name;
      backend: JAX backend name (default ``jax.default_backend()``).
    """
    if attn is None:
        return cfg.attn_impl
    if attn != "auto":
        return attn
    backend = backend or jax.default_backend()
    return "cudnn" if backend == "gpu" and cfg.dtype in ("bfloat16", "float16") else cfg.attn_impl


@dataclasses.dataclass(frozen=True)
class CompiledPolicy:
    """A VLA policy: ``policy(obs, *args)`` trims the prompt padding (when ``trim``) and runs
    the jitted decoder on the inference params.

    Attributes:
      jitted: ``jax.jit`` function ``jitted(state, obs, *args)``, taking the observation as
        given (untrimmed); ``jitted.lower(state, obs)`` compiles ahead of time (benchmarks),
        and compile-count checks read it.
      state: the inference params (LoRA folded, inference attention) passed to ``jitted``.
      trim: cut the prompt columns that are padding in the whole batch (``trim_prompt``).
    """

    jitted: Callable
    state: nnx.State
    trim: bool = True

    def __call__(self, obs: Observation, *args):
        return self.jitted(self.state, trim_prompt(obs) if self.trim else obs, *args)


def make_policy_fn(model, cfg: ModelConfig | None = None, *, stepwise: bool = False,
                   fold_lora: bool = True, trim: bool = True, attn: str | None = "auto"
                   ) -> CompiledPolicy:
    """Builds the policy: constrained greedy decoding of the whole answer, then parsing.

    The model is split once (graphdef + state) and the state is passed to a plain
    ``jax.jit`` as an argument (not closed over), so weights are not baked into the program
    (STYLE.md §7.5). Compiles once per batch shape.

    Args:
      model: ``VLA``.
      cfg: its ModelConfig (defaults to ``model.cfg``); kept for the factory signature.
      stepwise: decode one token per step (``decode_stepwise``) instead of jump-forward.
      fold_lora: decode with ``merge_lora(model)`` (no low-rank matmuls at run time).
      trim: cut the prompt columns that are padding in the whole batch (``trim_prompt``);
        compiles once per batch shape and kept prompt length.
      attn: attention kernel for decoding (``inference_attn``: ``auto`` = cuDNN on a GPU for
        bf16 models, else the config's); the params are the same under any kernel.

    Returns:
      a ``CompiledPolicy``: ``policy(obs) -> PosePrediction``; ``policy.jitted(state, obs)``
      and ``policy.state`` for lowering and benchmarks.
    """
    del cfg
    graphdef, state = _inference_split(model, fold_lora, attn)
    dec = decode.decode_stepwise if stepwise else decode.decode_jump

    @jax.jit
    def jitted(state, obs: Observation) -> PosePrediction:
        m = nnx.merge(graphdef, state)
        return decode.prediction_from_ids(dec(m, obs))

    return CompiledPolicy(jitted=jitted, state=state, trim=trim)


def _inference_split(model, fold_lora: bool, attn: str | None):
    """(graphdef, state) of the model as it decodes: LoRA folded, inference attention."""
    inf = merge_lora(model) if fold_lora else model
    impl = inference_attn(inf.cfg, attn)
    if impl != inf.cfg.attn_impl:
        inf = dataclasses.replace(inf.cfg, attn_impl=impl).load(nnx.state(inf, nnx.Param))
    return nnx.split(inf)


def make_best_of_n_fn(model, n: int, temperature: float = 1.0, *, stepwise: bool = False,
                      fold_lora: bool = True, trim: bool = True, attn: str | None = "auto"
                      ) -> CompiledPolicy:
    """Builds a best-of-N policy: the greedy answer plus ``n - 1`` constrained samples per
    observation, keeping the one the model itself scores highest (its log-likelihood).

    Candidate 0 is always the greedy answer, so the kept answer never scores below greedy
    decoding's; with ``n = 1`` it is greedy decoding. Samples are drawn at ``temperature``
    (``decode.decode_scored``, or ``decode.decode_candidates_stepwise`` with the same keys),
    scored at temperature 1. Compiles once per batch shape (and
    kept prompt length), like ``make_policy_fn``.

    Args:
      model: ``VLA``; n: candidates per observation (>= 1); temperature: sampling temperature;
      stepwise: decode one token per step (``decode.decode_candidates_stepwise``: the prompt
        encoded once and its cache shared by the n candidates) instead of jump-forward (the
        greedy row and the samples decoded as two batches, each prompt encoded n times);
      fold_lora, trim, attn: as ``make_policy_fn``.

    Returns:
      a ``CompiledPolicy``: ``policy(obs [B], key) -> (PosePrediction [B] of the kept
      answers, loglik [B, n])``.
    """
    if n < 1:
        raise ValueError(f"best-of-N needs n >= 1, got {n}")
    graphdef, state = _inference_split(model, fold_lora, attn)

    def candidates(m, obs: Observation, key: jax.Array):
        """``(ids [B, n, N], loglik [B, n])``, candidate 0 greedy."""
        if stepwise:
            return decode.decode_candidates_stepwise(m, obs, n, key, temperature)
        B = obs.tokens.shape[0]
        ids0, ll0 = decode.decode_scored(m, obs)
        if n == 1:
            return ids0[:, None], ll0[:, None]
        rep = jax.tree_util.tree_map(lambda x: jnp.repeat(x, n - 1, axis=0), obs)
        ids_s, ll_s = decode.decode_scored(m, rep, key, temperature)
        return (jnp.concatenate([ids0[:, None], ids_s.reshape(B, n - 1, -1)], axis=1),
                jnp.concatenate([ll0[:, None], ll_s.reshape(B, n - 1)], axis=1))

    @jax.jit
    def jitted(state, obs: Observation, key: jax.Array):
        ids, ll = candidates(nnx.merge(graphdef, state), obs, key)
        best = jnp.argmax(ll, axis=1)
        kept = jnp.take_along_axis(ids, best[:, None, None], axis=1)[:, 0]
        return decode.prediction_from_ids(kept), ll

    return CompiledPolicy(jitted=jitted, state=state, trim=trim)
