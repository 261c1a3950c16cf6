"""The VLA: ViT image tokens + a decoder-only LM that attends to them, with a KV cache."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx, struct

from crayon_jax.model.config import ModelConfig
from crayon_jax.model.layers import DecoderBlock, Dense, RMSNorm, ViT, _normal
from crayon_jax.types import Observation


@struct.dataclass
class DecodeState:
    """KV cache of one batch of decodes.

    Attributes:
      k, v: per LM layer ``[B, S, H, Dh]`` text keys/values by cache slot.
      mem_kv: per LM layer ``(k, v)`` of the image tokens ``[B, M, H, Dh]``.
      key_mask: ``[B, S]`` slots holding real tokens (prompt padding stays False).
      next_pos: ``[B]`` RoPE position of the next token (real tokens so far).
    """

    k: tuple
    v: tuple
    mem_kv: tuple
    key_mask: jax.Array
    next_pos: jax.Array


def positions_from_mask(mask: jax.Array, offset: jax.Array | int = 0) -> jax.Array:
    """RoPE positions ``[B, T]``: count of real tokens before each one (+ offset ``[B]``)."""
    pos = jnp.cumsum(mask.astype(jnp.int32), axis=-1) - 1
    return jnp.maximum(pos, 0) + jnp.asarray(offset, jnp.int32)[..., None]


class VLA(nnx.Module):
    """Vision-language-action model (see ``ModelConfig``).

    Param tree: ``vit/...``, ``lm/embed``, ``lm/blocks/<i>/{attn,mlp}/...`` (LoRA leaves
    ``lora_a``/``lora_b``; prompt adapter ``attn/adapter_prompt``/``attn/adapter_gate``),
    ``lm/norm``, ``lm/head``.
    """

    def __init__(self, cfg: ModelConfig, rngs: nnx.Rngs):
        dtype = jnp.dtype(cfg.dtype)
        self.cfg = cfg
        self.vit = ViT(cfg.image_size, cfg.patch_size, cfg.vit_dim, cfg.vit_depth,
                       cfg.vit_heads, cfg.vit_mlp, cfg.lm_dim, rngs=rngs, dtype=dtype)
        self.lm = nnx.Dict(
            embed=nnx.Param(_normal(rngs.params(), (cfg.vocab_size, cfg.lm_dim), 1.0)),
            blocks=nnx.List([
                DecoderBlock(cfg.lm_dim, cfg.lm_heads, cfg.lm_mlp, rngs=rngs,
                             lora_rank=cfg.lora_rank, lora_alpha=cfg.lora_alpha,
                             adapter_len=cfg.adapter_len
                             if i >= cfg.lm_depth - cfg.adapter_layers else 0,
                             dtype=dtype)
                for i in range(cfg.lm_depth)]),
            norm=RMSNorm(cfg.lm_dim, dtype),
            head=Dense(cfg.lm_dim, cfg.vocab_size, rngs=rngs, dtype=dtype),
        )
        self.dtype = dtype

    # -- pieces --------------------------------------------------------------------------------
    def encode_image(self, image: jax.Array) -> jax.Array:
        """``[B, S, S, 3]`` uint8 -> image tokens ``[B, M, lm_dim]``."""
        return self.vit(image)

    def memory_kv(self, mem: jax.Array) -> tuple:
        """Per-layer image keys/values from image tokens ``[B, M, D]``."""
        return tuple(blk.memory_kv(mem) for blk in self.lm["blocks"])

    def _run(self, tokens, positions, mem_kv, key_mask, caches, start, logits_from=0):
        x = self.lm["embed"][...][tokens].astype(self.dtype)
        new = []
        for i, blk in enumerate(self.lm["blocks"]):
            x, c = blk(x, positions, mem_kv[i], key_mask,
                       None if caches is None else caches[i], start)
            new.append(c)
        x = x[:, logits_from:]
        logits = self.lm["head"](self.lm["norm"](x)).astype(jnp.float32)
        return logits, new

    # -- teacher forcing -----------------------------------------------------------------------
    def __call__(self, image: jax.Array, tokens: jax.Array, token_mask: jax.Array,
                 logits_from: int = 0) -> jax.Array:
        """Next-token logits for whole sequences (training).

        Args:
          image: ``[B, S, S, 3]`` uint8.
          tokens: ``[B, T]`` int32 (left-padded prompt, then answer tokens).
          token_mask: ``[B, T]`` bool.
          logits_from: static first position to compute logits for (training needs only the
            answer's: ``L - 1``); saves the vocabulary projection of the prompt.

        Returns:
          logits ``[B, T - logits_from, V]`` float32; row ``t`` predicts token
          ``logits_from + t + 1``.
        """
        mem_kv = self.memory_kv(self.encode_image(image))
        logits, _ = self._run(tokens, positions_from_mask(token_mask), mem_kv, token_mask,
                              None, 0, logits_from)
        return logits

    # -- cached decoding -----------------------------------------------------------------------
    def init_state(self, obs: Observation, cache_len: int) -> DecodeState:
        """Empty cache of ``cache_len`` slots with the image memory of ``obs`` computed."""
        B = obs.tokens.shape[0]
        cfg = self.cfg
        shape = (B, cache_len, cfg.lm_heads, cfg.lm_dim // cfg.lm_heads)
        zeros = tuple(jnp.zeros(shape, self.dtype) for _ in range(cfg.lm_depth))
        return DecodeState(k=zeros, v=zeros, mem_kv=self.memory_kv(self.encode_image(obs.image)),
                           key_mask=jnp.zeros((B, cache_len), bool),
                           next_pos=jnp.zeros((B,), jnp.int32))

    def extend(self, state: DecodeState, tokens: jax.Array, mask: jax.Array, start
               ) -> tuple[jax.Array, DecodeState]:
        """Feeds a chunk of tokens into the cache at slots ``start .. start + T - 1``.

        Args:
          state: DecodeState.
          tokens: ``[B, T]`` int32; mask: ``[B, T]`` bool (False = padding, never attended).
          start: first cache slot (static int or traced scalar).

        Returns:
          logits ``[B, T, V]`` float32 and the updated state.
        """
        key_mask = jax.lax.dynamic_update_slice_in_dim(state.key_mask, mask, start, axis=1)
        pos = positions_from_mask(mask, state.next_pos)
        logits, caches = self._run(tokens, pos, state.mem_kv, key_mask,
                                   list(zip(state.k, state.v, strict=True)), start)
        return logits, DecodeState(
            k=tuple(c[0] for c in caches), v=tuple(c[1] for c in caches), mem_kv=state.mem_kv,
            key_mask=key_mask, next_pos=state.next_pos + mask.sum(-1).astype(jnp.int32))
