"""Model configs (presets tiny/small/base) with create / load / inputs_spec / fake_obs."""

from __future__ import annotations

import dataclasses
import re

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from crayon_jax import constants
from crayon_jax.model.freeze import path_str as _path_str
from crayon_jax.model.tokenizer import get_tokenizer
from crayon_jax.names import did_you_mean
from crayon_jax.types import Observation

# Freeze filters (regex over "/"-joined param paths, e.g. "lm/blocks/3/attn/q/lora_b").
# Stage 1 (pretraining from scratch) trains the base and leaves adapters at their zero init;
# stage 2 (finetuning) trains only adapters and the LM head, as LLaMA-Adapter/openpi do.
TRAIN_BASE = r"^(?!.*(lora_a|lora_b|adapter_prompt|adapter_gate)).*$"
TRAIN_ADAPTERS = r"^(.*/(lora_a|lora_b|adapter_prompt|adapter_gate)|lm/head/.*)$"
TRAIN_ALL = r".*"


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    """Architecture and training knobs of the VLA (frozen, hashable: usable as a jit static).

    Vision: a ViT over ``image_size`` x ``image_size`` images with square patches of
    ``patch_size`` px. Language: a decoder-only transformer (RMSNorm, RoPE, SwiGLU) whose every
    layer also attends to the image tokens (one softmax over [image tokens; text so far]), plus
    LoRA on q/k/v/o and the MLP projections and LLaMA-Adapter zero-gated prompts.

    Attributes:
      name: preset name.
      image_size, patch_size: ViT input and patch sizes (px).
      vit_dim, vit_depth, vit_heads, vit_mlp: ViT width, layers, heads, MLP hidden size.
      lm_dim, lm_depth, lm_heads, lm_mlp: LM width, layers, heads, SwiGLU hidden size.
      max_prompt_len: fixed prompt length L (BOS + wrapped question, left-padded).
      lora_rank: LoRA rank on the LM projections (0 = none); lora_alpha: scale numerator.
      adapter_len: learned prompt tokens per adapted layer (0 = none).
      adapter_layers: number of last LM layers with prompt adapters.
      dtype: compute dtype ("float32" or "bfloat16"); params stay float32.
      attn_impl: attention kernel (``layers.sdpa``): ``einsum`` (portable, float32 scores),
        ``xla`` or ``cudnn`` (``jax.nn.dot_product_attention``; cudnn = fused flash attention,
        NVIDIA GPUs and bf16 only). Not part of the param tree: a checkpoint loads under any.
      trainable: regex over param paths selecting what a training step updates.
      w_text, w_proj, w_ortho: loss weights (paper: 0.4 L_T + 0.3 L_P + 0.3 L_O).
      copy_head: a pointer-generator output that can copy earlier number tokens of the text
        (``vla.VLA``; params ``copy/...``); copy_dim: its query/key width.
    """

    name: str = "tiny"
    image_size: int = constants.IMAGE_SIZE
    patch_size: int = 112
    vit_dim: int = 16
    vit_depth: int = 2
    vit_heads: int = 1
    vit_mlp: int = 32
    lm_dim: int = 64
    lm_depth: int = 2
    lm_heads: int = 4
    lm_mlp: int = 256
    max_prompt_len: int = 168
    lora_rank: int = 4
    lora_alpha: float = 4.0
    adapter_len: int = 4
    adapter_layers: int = 2
    dtype: str = "float32"
    attn_impl: str = "einsum"
    trainable: str = TRAIN_ALL
    w_text: float = 0.4
    w_proj: float = 0.3
    w_ortho: float = 0.3
    copy_head: bool = False
    copy_dim: int = 32

    def __post_init__(self):
        from crayon_jax.model.layers import ATTN_IMPLS

        if self.attn_impl not in ATTN_IMPLS:
            raise ValueError(f"unknown attn_impl {self.attn_impl!r} (have {ATTN_IMPLS})")
        if self.image_size % self.patch_size:
            raise ValueError(f"patch_size {self.patch_size} does not divide {self.image_size}")
        for d, h in ((self.vit_dim, self.vit_heads), (self.lm_dim, self.lm_heads)):
            if d % h or (d // h) % 2:
                raise ValueError(f"dim {d} must split into {h} heads of even size")

    @property
    def n_patches(self) -> int:
        """Image tokens per image."""
        return (self.image_size // self.patch_size) ** 2

    @property
    def vocab_size(self) -> int:
        """Token vocabulary size (from the task tokenizer)."""
        return get_tokenizer().vocab_size

    @property
    def answer_len(self) -> int:
        """Answer tokens (EOS included)."""
        return get_tokenizer().grammar.length

    def create(self, key: jax.Array):
        """A freshly initialised ``VLA`` (LoRA B and adapter gates are zero)."""
        from crayon_jax.model.vla import VLA

        return VLA(self, nnx.Rngs(params=key))

    def abstract(self):
        """The model with ``jax.ShapeDtypeStruct`` leaves (no memory, no FLOPs)."""
        return nnx.eval_shape(lambda: self.create(jax.random.key(0)))

    def load(self, params: nnx.State, *, missing_ok: str | None = None,
             key: jax.Array | None = None):
        """A model with externally supplied params, checked against this config's tree.

        As openpi's ``BaseModelConfig.load``: the structure comes from ``eval_shape``; every
        leaf of ``params`` must exist in it with the same shape and dtype. Leaves whose path
        matches ``missing_ok`` (e.g. ``TRAIN_ADAPTERS`` when loading a base checkpoint into an
        adapter model) may be absent and keep a fresh init from ``key``.

        Raises:
          ValueError: listing unexpected, missing or mis-shaped leaves.
        """
        graphdef, abstract = nnx.split(self.abstract())
        want = {_path_str(p): v for p, v in nnx.to_flat_state(abstract)}
        got = {_path_str(p): v for p, v in nnx.to_flat_state(params)}
        errors = [f"unexpected {p}" for p in got if p not in want]
        for p, v in want.items():
            if p not in got:
                if missing_ok is None or not re.fullmatch(missing_ok, p):
                    errors.append(f"missing {p}")
            elif (tuple(got[p].get_value().shape) != tuple(v.get_value().shape)
                  or got[p].get_value().dtype != v.get_value().dtype):
                errors.append(f"{p}: got {got[p].get_value().shape} {got[p].get_value().dtype}, "
                              f"want {v.get_value().shape} {v.get_value().dtype}")
        if errors:
            raise ValueError("params do not match the model: " + "; ".join(errors[:20]))
        if len(got) == len(want):
            return nnx.merge(graphdef, params)
        model = self.create(jax.random.key(0) if key is None else key)
        nnx.update(model, params)
        return model

    def inputs_spec(self, batch: int = 1) -> Observation:
        """Observation of ``jax.ShapeDtypeStruct`` for a batch (for ``eval_shape``/lowering)."""
        L, s = self.max_prompt_len, self.image_size
        return Observation(
            image=jax.ShapeDtypeStruct((batch, s, s, 3), jnp.uint8),
            tokens=jax.ShapeDtypeStruct((batch, L), jnp.int32),
            token_mask=jax.ShapeDtypeStruct((batch, L), jnp.bool_),
        )

    def fake_obs(self, batch: int = 2, key: jax.Array | None = None,
                 levels: str = "abcd") -> Observation:
        """A valid random Observation: random image, real prompts with random numbers.

        Row i has prompt level ``levels[i % len(levels)]`` (paper's Input (a)-(d)) and task
        pull / push alternating.
        """
        from crayon_jax.prompts import templates

        rng = np.random.default_rng(0 if key is None else int(jax.random.randint(key, (), 0,
                                                                                  2**30)))
        qs = [templates.question_text(
            levels[i % len(levels)], rng.integers(0, templates.PIXEL_MAX + 1, 2),
            *rng.integers(templates.BIN_MIN, templates.BIN_MAX + 1, (3, 2)),
            task=("pull", "push")[i % 2]) for i in range(batch)]
        tokens, mask = get_tokenizer().encode_prompts(qs, self.max_prompt_len)
        image = rng.integers(0, 256, (batch, self.image_size, self.image_size, 3), np.uint8)
        return Observation(image=jnp.asarray(image), tokens=jnp.asarray(tokens),
                           token_mask=jnp.asarray(mask))


CONFIGS: dict[str, ModelConfig] = {
    # CI: trains in seconds on a CPU. 9 image tokens and a narrow ViT: its tests memorise
    # from the text (tests/model/test_overfit.py), and the LM's cost is per token. 4 heads of
    # 16 and a 256-wide MLP memorised 64 samples in ~200 steps where 2 heads / 128 had not
    # in 300 (0.17 s a 16-sample step on 2 CPU cores without adapters).
    "tiny": ModelConfig(),
    # One GPU, batched evaluation of thousands of trials: ~35M params, 144 image tokens.
    "small": ModelConfig(
        name="small", patch_size=28, vit_dim=384, vit_depth=6, vit_heads=6, vit_mlp=1536,
        lm_dim=512, lm_depth=6, lm_heads=8, lm_mlp=1536, lora_rank=16, lora_alpha=16.0,
        adapter_len=10, adapter_layers=6, dtype="bfloat16"),
    # The 2-core CPU policy (train config ``cpu``): 144 image tokens of 28 px, so a 5 px wide
    # crayon stroke of 10-45 px covers whole patches (``tiny``'s 112 px patches average it
    # away), a narrow ViT and the ``tiny`` LM. Synthetic 16-sample steps on this CPU, shared
    # with a converter: tiny 0.52 s, this 0.77 s (20.9 samples/s), 24 px patches 0.84 s,
    # with a 96-wide 3-layer LM 1.13 s.
    "cpu": ModelConfig(
        name="cpu", patch_size=28, vit_dim=64, vit_depth=2, vit_heads=2, vit_mlp=128),
    # ~330M params, 576 image tokens (ViT-B/14 at 336 px, as CLIP-L/14@336 gives 576).
    "base": ModelConfig(
        name="base", patch_size=14, vit_dim=768, vit_depth=12, vit_heads=12, vit_mlp=3072,
        lm_dim=1024, lm_depth=18, lm_heads=16, lm_mlp=2816, lora_rank=16, lora_alpha=16.0,
        adapter_len=10, adapter_layers=18, dtype="bfloat16"),
}


def get_config(name: str) -> ModelConfig:
    """A preset by name, with a "did you mean" for typos."""
    if name not in CONFIGS:
        raise ValueError(f"unknown model config {name!r}{did_you_mean(name, CONFIGS)} "
                         f"(have {sorted(CONFIGS)})")
    return CONFIGS[name]
