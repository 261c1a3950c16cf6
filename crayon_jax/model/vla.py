"""The VLA: ViT image tokens + a decoder-only LM that attends to them, with a KV cache."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import nnx, struct

from crayon_jax.model.config import ModelConfig
from crayon_jax.model.layers import _NEG, DecoderBlock, Dense, RMSNorm, ViT, _normal
from crayon_jax.model.tokenizer import NUM_MAX, NUM_MIN, get_tokenizer


@struct.dataclass
class DecodeState:
    """KV cache of one batch of decodes: image tokens in slots ``0..M-1``, text after them.

    Attributes:
      k, v: per LM layer ``[B, M + S, H, Dh]`` keys/values by slot (slot ``M + t`` holds text
        cache position ``t``).
      key_mask: ``[B, M + S]`` slots holding real keys (image slots True, prompt padding and
        unwritten slots False).
      next_pos: ``[B]`` RoPE position of the next token (real tokens so far).
      copy_k: ``[B, S, C]`` copy-head keys of the text slots (``C = 0`` without a copy head).
      copy_ids: ``[B, S]`` int32 token ids of the text slots (what the copy head copies).
    """

    k: tuple
    v: tuple
    key_mask: jax.Array
    next_pos: jax.Array
    copy_k: jax.Array
    copy_ids: jax.Array


def positions_from_mask(mask: jax.Array, offset: jax.Array | int = 0) -> jax.Array:
    """RoPE positions ``[B, T]``: count of real tokens before each one (+ offset ``[B]``)."""
    pos = jnp.cumsum(mask.astype(jnp.int32), axis=-1) - 1
    return jnp.maximum(pos, 0) + jnp.asarray(offset, jnp.int32)[..., None]


class VLA(nnx.Module):
    """Vision-language-action model (see ``ModelConfig``).

    Param tree: ``vit/...``, ``lm/embed``, ``lm/blocks/<i>/{attn,mlp}/...`` (LoRA leaves
    ``lora_a``/``lora_b``; prompt adapter ``attn/adapter_prompt``/``attn/adapter_gate``),
    ``lm/norm``, ``lm/head``, and with ``cfg.copy_head`` ``copy/{q,k,gate}``.

    Copy head (``cfg.copy_head``, a pointer-generator output): the next-token distribution
    is ``g * softmax(head(h)) + (1 - g) * sum_j a_j [id_j = v]``, where ``a`` attends from the
    current position over the earlier number tokens of the text (prompt and answer so far) and
    ``g = sigmoid(gate(h))``. The answer copies the question's contact pixel; a pretrained LLM
    (the paper's LLaMA) brings induction heads for that, a small LM trained from scratch forms
    them late or not at all (RESULTS.md, Training). Its output is returned as log-probabilities
    in place of logits: every consumer takes softmax / log_softmax / argmax of them.
    """

    def __init__(self, cfg: ModelConfig, rngs: nnx.Rngs):
        dtype = jnp.dtype(cfg.dtype)
        self.cfg = cfg
        self.vit = ViT(cfg.image_size, cfg.patch_size, cfg.vit_dim, cfg.vit_depth,
                       cfg.vit_heads, cfg.vit_mlp, cfg.lm_dim, rngs=rngs, dtype=dtype,
                       attn_impl=cfg.attn_impl)
        self.lm = nnx.Dict(
            embed=nnx.Param(_normal(rngs.params(), (cfg.vocab_size, cfg.lm_dim), 1.0)),
            blocks=nnx.List([
                DecoderBlock(cfg.lm_dim, cfg.lm_heads, cfg.lm_mlp, rngs=rngs,
                             lora_rank=cfg.lora_rank, lora_alpha=cfg.lora_alpha,
                             adapter_len=cfg.adapter_len
                             if i >= cfg.lm_depth - cfg.adapter_layers else 0,
                             dtype=dtype, attn_impl=cfg.attn_impl)
                for i in range(cfg.lm_depth)]),
            norm=RMSNorm(cfg.lm_dim, dtype),
            head=Dense(cfg.lm_dim, cfg.vocab_size, rngs=rngs, dtype=dtype),
        )
        if cfg.copy_head:
            c = cfg.copy_dim
            self.copy = nnx.Dict(q=Dense(cfg.lm_dim, c, rngs=rngs),
                                 k=Dense(cfg.lm_dim, c, rngs=rngs),
                                 gate=Dense(cfg.lm_dim, 1, rngs=rngs, bias=True))
        self.dtype = dtype
        tok = get_tokenizer()
        self._num_ids = (tok.number_id(NUM_MIN), tok.number_id(NUM_MAX))

    # -- pieces --------------------------------------------------------------------------------
    def encode_image(self, image: jax.Array) -> jax.Array:
        """``[B, S, S, 3]`` uint8 -> image tokens ``[B, M, lm_dim]``."""
        return self.vit(image)

    def memory_kv(self, mem: jax.Array) -> tuple:
        """Per-layer image keys/values from image tokens ``[B, M, D]``."""
        return tuple(blk.memory_kv(mem) for blk in self.lm["blocks"])

    def _run(self, tokens, positions, key_mask, kvs, start, logits_from=0):
        x = self.lm["embed"][...][tokens].astype(self.dtype)
        new = []
        for blk, kv in zip(self.lm["blocks"], kvs, strict=True):
            x, kv = blk(x, positions, key_mask, kv, start)
            new.append(kv)
        h = self.lm["norm"](x)
        logits = self.lm["head"](h[:, logits_from:]).astype(jnp.float32)
        return logits, new, h

    def _copy_mix(self, h, logits, state: DecodeState, key_mask, text_start, tokens,
                  logits_from):
        """Pointer-generator mix of the head's logits with copies of earlier number tokens.

        Args:
          h: ``[B, T, D]`` final hidden states of the chunk; logits: ``[B, T', V]`` of its
            last ``T'`` positions (``T' = T - logits_from``, or 1 for ``-1``).
          state: the cache before this chunk; key_mask: ``[B, M + S]`` its key mask with the
            chunk written (``extend``'s); text_start: the chunk's first text slot.
          tokens: ``[B, T]`` the chunk.

        Returns:
          ``([B, T', V]`` log-probabilities, copy_k ``[B, S, C]``, copy_ids ``[B, S]``).
        """
        if not self.cfg.copy_head:
            return logits, state.copy_k, state.copy_ids
        T = tokens.shape[1]
        first = T + logits_from if logits_from < 0 else logits_from
        ck = jax.lax.dynamic_update_slice_in_dim(
            state.copy_k, self.copy["k"](h).astype(jnp.float32), text_start, axis=1)
        ids = jax.lax.dynamic_update_slice_in_dim(state.copy_ids, tokens, text_start, axis=1)
        hq = h[:, first:]
        q = self.copy["q"](hq).astype(jnp.float32)
        S = ids.shape[1]
        slot = jnp.arange(S)
        lo, hi = self._num_ids
        ok = key_mask[:, self.cfg.n_patches:] & (ids >= lo) & (ids <= hi)  # [B, S]
        qpos = text_start + first + jnp.arange(T - first)  # text slot of each query row
        ok = ok[:, None, :] & (slot[None, None, :] <= qpos[None, :, None])  # [B, T', S]
        s = jnp.einsum("btc,bsc->bts", q, ck) / jnp.sqrt(float(q.shape[-1]))
        a = jax.nn.softmax(jnp.where(ok, s, _NEG), axis=-1) * ok
        p_copy = jnp.einsum("bts,bsv->btv", a, jax.nn.one_hot(ids, logits.shape[-1]))
        any_ok = ok.any(-1, keepdims=True)
        g = self.copy["gate"](hq).astype(jnp.float32)
        log_g = jnp.where(any_ok, jax.nn.log_sigmoid(g), 0.0)
        log_1mg = jnp.where(any_ok, jax.nn.log_sigmoid(-g), -jnp.inf)
        mixed = jnp.logaddexp(log_g + jax.nn.log_softmax(logits, axis=-1),
                              log_1mg + jnp.log(jnp.maximum(p_copy, 1e-30)))
        return mixed, ck, ids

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
        state = self.init_state(image, tokens.shape[1])
        logits, _ = self.extend(state, tokens, token_mask, 0, logits_from)
        return logits

    # -- cached decoding -----------------------------------------------------------------------
    def init_state(self, image: jax.Array, cache_len: int) -> DecodeState:
        """A cache of ``cache_len`` text slots after the image keys/values of ``image``.

        Args:
          image: ``[B, S, S, 3]`` uint8.
          cache_len: text slots (prompt + answer).
        """
        mem = self.encode_image(image)
        B, M = mem.shape[:2]
        cfg = self.cfg
        c = cfg.copy_dim if cfg.copy_head else 0
        pad = jnp.zeros((B, cache_len, cfg.lm_heads, cfg.lm_dim // cfg.lm_heads), self.dtype)
        kv = [tuple(jnp.concatenate([a.astype(self.dtype), pad], axis=1) for a in layer)
              for layer in self.memory_kv(mem)]
        return DecodeState(k=tuple(a for a, _ in kv), v=tuple(b for _, b in kv),
                           key_mask=jnp.concatenate([jnp.ones((B, M), bool),
                                                     jnp.zeros((B, cache_len), bool)], axis=1),
                           next_pos=jnp.zeros((B,), jnp.int32),
                           copy_k=jnp.zeros((B, cache_len, c), jnp.float32),
                           copy_ids=jnp.zeros((B, cache_len), jnp.int32))

    def extend(self, state: DecodeState, tokens: jax.Array, mask: jax.Array, start,
               logits_from: int = 0) -> tuple[jax.Array, DecodeState]:
        """Feeds a chunk of tokens into the cache at text slots ``start .. start + T - 1``.

        Args:
          state: DecodeState.
          tokens: ``[B, T]`` int32; mask: ``[B, T]`` bool (False = padding, never attended).
          start: first text slot (static int or traced scalar).
          logits_from: static first chunk position to return logits for (``-1``: the last).

        Returns:
          logits ``[B, T - logits_from, V]`` float32 (``[B, 1, V]`` for ``-1``) and the
          updated state.
        """
        slot = self.cfg.n_patches + start
        key_mask = jax.lax.dynamic_update_slice_in_dim(state.key_mask, mask, slot, axis=1)
        pos = positions_from_mask(mask, state.next_pos)
        logits, kvs, h = self._run(tokens, pos, key_mask,
                                   list(zip(state.k, state.v, strict=True)), slot, logits_from)
        logits, copy_k, copy_ids = self._copy_mix(h, logits, state, key_mask, start, tokens,
                                                  logits_from)
        return logits, DecodeState(
            k=tuple(c[0] for c in kvs), v=tuple(c[1] for c in kvs), key_mask=key_mask,
            next_pos=state.next_pos + mask.sum(-1).astype(jnp.int32), copy_k=copy_k,
            copy_ids=copy_ids)
