"""Transformer layers: LoRA dense, RoPE, image-attending causal attention, ViT."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import nnx

_NEG = -1e30


def _normal(key, shape, std):
    return std * jax.random.normal(key, shape, jnp.float32)


class Dense(nnx.Module):
    """``y = x W (+ b) + scale * (x A) B``: a linear layer with optional LoRA.

    ``lora_b`` starts at zero, so a fresh LoRA leaves the output bitwise unchanged (adding
    exact zeros). Params: ``kernel [in, out]``, ``bias [out]``, ``lora_a [in, r]``,
    ``lora_b [r, out]``.
    """

    def __init__(self, d_in: int, d_out: int, *, rngs: nnx.Rngs, bias: bool = False,
                 lora_rank: int = 0, lora_alpha: float = 1.0, dtype=jnp.float32,
                 std: float | None = None):
        std = 1.0 / math.sqrt(d_in) if std is None else std
        self.kernel = nnx.Param(_normal(rngs.params(), (d_in, d_out), std))
        self.bias = nnx.Param(jnp.zeros((d_out,), jnp.float32)) if bias else None
        self.lora_rank = lora_rank
        if lora_rank:
            self.lora_a = nnx.Param(_normal(rngs.params(), (d_in, lora_rank), 1 / math.sqrt(d_in)))
            self.lora_b = nnx.Param(jnp.zeros((lora_rank, d_out), jnp.float32))
            self.lora_scale = lora_alpha / lora_rank
        self.dtype = dtype

    def __call__(self, x: jax.Array) -> jax.Array:
        """``[..., in] -> [..., out]`` in the compute dtype."""
        x = x.astype(self.dtype)
        y = x @ self.kernel[...].astype(self.dtype)
        if self.bias is not None:
            y = y + self.bias[...].astype(self.dtype)
        if self.lora_rank:
            low = x @ self.lora_a[...].astype(self.dtype)
            y = y + (self.lora_scale * low) @ self.lora_b[...].astype(self.dtype)
        return y


class RMSNorm(nnx.Module):
    """RMS normalisation with a learned scale (computed in float32)."""

    def __init__(self, dim: int, dtype=jnp.float32):
        self.scale = nnx.Param(jnp.ones((dim,), jnp.float32))
        self.dtype = dtype

    def __call__(self, x):
        xf = x.astype(jnp.float32)
        y = xf * jax.lax.rsqrt(jnp.mean(xf * xf, -1, keepdims=True) + 1e-6)
        return (y * self.scale[...]).astype(self.dtype)


def rope(x: jax.Array, positions: jax.Array, theta: float = 10000.0) -> jax.Array:
    """Rotary position embedding.

    Args:
      x: ``[B, T, H, Dh]`` (Dh even).
      positions: ``[B, T]`` integer positions.

    Returns:
      rotated x, same shape and dtype.
    """
    half = x.shape[-1] // 2
    freq = theta ** (-jnp.arange(half, dtype=jnp.float32) / half)
    ang = positions.astype(jnp.float32)[..., None, None] * freq  # [B, T, 1, half]
    cos, sin = jnp.cos(ang), jnp.sin(ang)
    x1, x2 = x[..., :half].astype(jnp.float32), x[..., half:].astype(jnp.float32)
    return jnp.concatenate([x1 * cos - x2 * sin, x2 * cos + x1 * sin], -1).astype(x.dtype)


def _heads(x, n):
    return x.reshape(x.shape[:-1] + (n, x.shape[-1] // n))


ATTN_IMPLS = ("einsum", "xla", "cudnn")


def sdpa(q: jax.Array, keys: jax.Array, vals: jax.Array, allowed: jax.Array,
         impl: str = "einsum") -> jax.Array:
    """Masked scaled dot-product attention, one softmax over all keys.

    Args:
      q: ``[B, T, H, Dh]``; keys, vals: ``[B, S, H, Dh]``; allowed: ``[B, T, S]`` bool (every
        query row must allow at least one key) or None (all keys visible).
      impl: ``einsum`` (scores in float32, then softmax), or ``jax.nn.dot_product_attention``
        with ``implementation="xla"`` / ``"cudnn"`` (fused flash attention on NVIDIA GPUs;
        bf16/fp16 only).

    Returns:
      ``[B, T, H, Dh]`` in the dtype of ``vals``.
    """
    if impl == "einsum":
        scale = 1.0 / math.sqrt(q.shape[-1])
        s = jnp.einsum("bthd,bshd->bhts", q, keys.astype(q.dtype),
                       preferred_element_type=jnp.float32) * scale
        if allowed is not None:
            s = jnp.where(allowed[:, None], s, _NEG)
        p = jax.nn.softmax(s, -1).astype(vals.dtype)
        return jnp.einsum("bhts,bshd->bthd", p, vals)
    if impl in ("xla", "cudnn"):
        mask = None if allowed is None else allowed[:, None]
        return jax.nn.dot_product_attention(q, keys.astype(q.dtype), vals.astype(q.dtype),
                                            mask=mask, implementation=impl).astype(vals.dtype)
    raise ValueError(f"unknown attention implementation {impl!r} (have {ATTN_IMPLS})")


class Attention(nnx.Module):
    """Causal self-attention whose keys also include image-token memory, plus an optional
    LLaMA-Adapter prompt (separate softmax, scaled per head by ``tanh(adapter_gate)``, gate
    zero-initialised).

    Keys are laid out by *slot*: the ``M`` image tokens take slots ``0 .. M-1`` (no RoPE,
    always visible) and text token ``t`` takes slot ``M + t``; a query at slot ``i`` sees the
    valid keys at slots ``<= i``. One softmax runs over image and text keys together.
    """

    def __init__(self, dim, heads, *, rngs, lora_rank=0, lora_alpha=1.0, adapter_len=0,
                 dtype=jnp.float32, attn_impl="einsum"):
        kw = dict(rngs=rngs, lora_rank=lora_rank, lora_alpha=lora_alpha, dtype=dtype)
        self.q, self.k, self.v = (Dense(dim, dim, **kw) for _ in range(3))
        self.o = Dense(dim, dim, **kw)
        self.heads = heads
        self.adapter_len = adapter_len
        if adapter_len:
            self.adapter_prompt = nnx.Param(_normal(rngs.params(), (adapter_len, dim), 0.02))
            self.adapter_gate = nnx.Param(jnp.zeros((heads,), jnp.float32))
        self.dtype = dtype
        self.attn_impl = attn_impl

    def memory_kv(self, mem: jax.Array):
        """Keys/values of image tokens ``[B, M, D] -> 2 x [B, M, H, Dh]`` (no RoPE)."""
        return _heads(self.k(mem), self.heads), _heads(self.v(mem), self.heads)

    def __call__(self, x, positions, key_mask, kv, start):
        """Attends from a chunk of T tokens at slots ``start .. start + T - 1``.

        Args:
          x: ``[B, T, D]`` normalised inputs.
          positions: ``[B, T]`` RoPE positions.
          key_mask: ``[B, S]`` valid keys by slot (image slots True; covers the chunk).
          kv: this layer's ``(k, v)`` ``2 x [B, S, H, Dh]`` by slot; the chunk's own keys and
            values are written into it at ``start`` (image keys already in slots ``0..M-1``).
          start: slot of the chunk's first token (int or traced scalar, ``>= M``).

        Returns:
          ``[B, T, D]`` output and the updated ``(k, v)``.
        """
        B, T, _ = x.shape
        q = rope(_heads(self.q(x), self.heads), positions)
        k = rope(_heads(self.k(x), self.heads), positions)
        v = _heads(self.v(x), self.heads)
        ck, cv = kv
        keys = jax.lax.dynamic_update_slice_in_dim(ck, k.astype(ck.dtype), start, axis=1)
        vals = jax.lax.dynamic_update_slice_in_dim(cv, v.astype(cv.dtype), start, axis=1)
        q_slot = start + jnp.arange(T)
        k_slot = jnp.arange(keys.shape[1])
        allowed = key_mask[:, None, :] & (k_slot[None, :] <= q_slot[:, None])[None]
        out = sdpa(q, keys, vals.astype(self.dtype), allowed, self.attn_impl)
        if self.adapter_len:
            scale = 1.0 / math.sqrt(q.shape[-1])
            pa = self.adapter_prompt[...]
            ak, av = _heads(self.k(pa), self.heads), _heads(self.v(pa), self.heads)
            s_a = jnp.einsum("bthd,ahd->bhta", q, ak, preferred_element_type=jnp.float32)
            p_a = jax.nn.softmax(s_a * scale, -1).astype(self.dtype)
            gate = jnp.tanh(self.adapter_gate[...]).astype(self.dtype)
            out = out + gate[:, None] * jnp.einsum("bhta,ahd->bthd", p_a, av)
        return self.o(out.reshape(B, T, -1)), (keys, vals)


class SwiGLU(nnx.Module):
    """LLaMA MLP ``w2(silu(w1 x) * w3 x)`` (LoRA on all three)."""

    def __init__(self, dim, hidden, *, rngs, lora_rank=0, lora_alpha=1.0, dtype=jnp.float32):
        kw = dict(rngs=rngs, lora_rank=lora_rank, lora_alpha=lora_alpha, dtype=dtype)
        self.w1, self.w3 = Dense(dim, hidden, **kw), Dense(dim, hidden, **kw)
        self.w2 = Dense(hidden, dim, **kw)

    def __call__(self, x):
        return self.w2(jax.nn.silu(self.w1(x)) * self.w3(x))


class DecoderBlock(nnx.Module):
    """Pre-norm decoder layer: attention over [image memory; causal text], then SwiGLU."""

    def __init__(self, dim, heads, mlp, *, rngs, lora_rank=0, lora_alpha=1.0, adapter_len=0,
                 dtype=jnp.float32, attn_impl="einsum"):
        self.attn_norm = RMSNorm(dim, dtype)
        self.mem_norm = RMSNorm(dim, dtype)
        self.attn = Attention(dim, heads, rngs=rngs, lora_rank=lora_rank, lora_alpha=lora_alpha,
                              adapter_len=adapter_len, dtype=dtype, attn_impl=attn_impl)
        self.mlp_norm = RMSNorm(dim, dtype)
        self.mlp = SwiGLU(dim, mlp, rngs=rngs, lora_rank=lora_rank, lora_alpha=lora_alpha,
                          dtype=dtype)

    def memory_kv(self, mem):
        """This layer's image keys/values ``2 x [B, M, H, Dh]`` from ``mem [B, M, D]``."""
        return self.attn.memory_kv(self.mem_norm(mem))

    def __call__(self, x, positions, key_mask, kv, start):
        """``[B, T, D] -> [B, T, D]``, updated layer ``(k, v)`` (see ``Attention``)."""
        h, kv = self.attn(self.attn_norm(x), positions, key_mask, kv, start)
        x = x + h.astype(x.dtype)
        x = x + self.mlp(self.mlp_norm(x)).astype(x.dtype)
        return x, kv


class ViTBlock(nnx.Module):
    """Pre-LN bidirectional transformer block with a GELU MLP."""

    def __init__(self, dim, heads, mlp, *, rngs, dtype=jnp.float32, attn_impl="einsum"):
        self.norm1 = nnx.LayerNorm(dim, rngs=rngs, dtype=dtype)
        self.qkv = Dense(dim, 3 * dim, rngs=rngs, bias=True, dtype=dtype)
        self.proj = Dense(dim, dim, rngs=rngs, bias=True, dtype=dtype)
        self.norm2 = nnx.LayerNorm(dim, rngs=rngs, dtype=dtype)
        self.fc1 = Dense(dim, mlp, rngs=rngs, bias=True, dtype=dtype)
        self.fc2 = Dense(mlp, dim, rngs=rngs, bias=True, dtype=dtype)
        self.heads = heads
        self.attn_impl = attn_impl

    def __call__(self, x):
        q, k, v = jnp.split(_heads(self.qkv(self.norm1(x)), 3 * self.heads), 3, axis=-2)
        a = sdpa(q, k, v, None, self.attn_impl).reshape(x.shape[:-1] + (-1,))
        x = x + self.proj(a).astype(x.dtype)
        return x + self.fc2(jax.nn.gelu(self.fc1(self.norm2(x)))).astype(x.dtype)


class ViT(nnx.Module):
    """Vision transformer over ``[B, S, S, 3]`` uint8 images -> ``[B, N, out_dim]`` tokens."""

    def __init__(self, image_size, patch, dim, depth, heads, mlp, out_dim, *, rngs,
                 dtype=jnp.float32, attn_impl="einsum"):
        self.patch = patch
        n = (image_size // patch) ** 2
        self.patch_embed = Dense(patch * patch * 3, dim, rngs=rngs, bias=True, dtype=dtype)
        self.pos_embed = nnx.Param(_normal(rngs.params(), (n, dim), 0.02))
        self.blocks = nnx.List([ViTBlock(dim, heads, mlp, rngs=rngs, dtype=dtype,
                                         attn_impl=attn_impl) for _ in range(depth)])
        self.norm = nnx.LayerNorm(dim, rngs=rngs, dtype=dtype)
        self.out = Dense(dim, out_dim, rngs=rngs, bias=True, dtype=dtype)
        self.dtype = dtype

    def __call__(self, image: jax.Array) -> jax.Array:
        B, S, _, C = image.shape
        p, g = self.patch, image.shape[1] // self.patch
        x = (image.astype(self.dtype) / 127.5 - 1.0).reshape(B, g, p, g, p, C)
        x = x.transpose(0, 1, 3, 2, 4, 5).reshape(B, g * g, p * p * C)
        x = self.patch_embed(x) + self.pos_embed[...].astype(self.dtype)
        for blk in self.blocks:
            x = blk(x)
        return self.out(self.norm(x))
