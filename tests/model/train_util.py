"""Test-side training helpers: synthetic samples, a typed batch, loss and a jitted step.

(The training loop proper belongs to ``crayon_jax/train/``; this is the minimum the model
tests need: teacher-forced L_T + L_P + L_O through the freeze filter.)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import nnx, struct

from crayon_jax import geometry, losses
from crayon_jax.model import heads
from crayon_jax.model.freeze import split_trainable
from crayon_jax.model.tokenizer import get_tokenizer
from crayon_jax.prompts import draw, text
from crayon_jax.types import Camera, Pose, Prompt


@struct.dataclass
class TrainBatch:
    """Teacher-forcing batch: ``tokens [B, L + N]`` = left-padded prompt + answer (EOS last)."""

    image: jax.Array
    tokens: jax.Array
    token_mask: jax.Array
    answer: jax.Array
    contact_cam: jax.Array
    K: jax.Array
    prompt: Prompt


def _unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def synth_samples(n: int, seed: int = 0, level: str = "d"):
    """n samples with camera = world frame: random plain-colour images, drawn prompts, texts.

    Returns:
      dict of numpy arrays/lists: image [n,336,336,3] uint8, question, answer (str lists),
      contact_cam [n,3], K [n,3,3], prompt (batched Prompt), pose (batched Pose).
    """
    rng = np.random.default_rng(seed)
    K = np.asarray(geometry.intrinsics(), np.float64)
    cam = Camera(K=K, world_from_cam=np.eye(4))
    out = {k: [] for k in ("image", "question", "answer", "contact_cam", "prompts", "poses")}
    while len(out["image"]) < n:
        p = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(2.0, 3.0)])
        z = _unit(rng.normal(size=3) + np.array([0, 0, 1.5]))
        y = _unit(np.cross(z, rng.normal(size=3)))
        m = _unit(rng.normal(size=3))
        pose = Pose(contact=p, up=z, forward=y, move_dir=m)
        prompt = jax.tree_util.tree_map(np.asarray, draw.prompt_from_pose(pose, cam))
        if not np.all(prompt.valid):
            continue
        bg = np.broadcast_to(rng.integers(0, 256, 3, dtype=np.uint8), (336, 336, 3))
        out["image"].append(draw.draw_prompt(bg, prompt, level))
        out["question"].append(text.question_for(prompt, level))
        out["answer"].append(text.answer_for(prompt, pose, cam))
        out["contact_cam"].append(p)
        out["prompts"].append(prompt)
        out["poses"].append(pose)
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: np.stack(a), *xs)  # noqa: E731
    return dict(image=np.stack(out["image"]), question=out["question"], answer=out["answer"],
                contact_cam=np.stack(out["contact_cam"]).astype(np.float32),
                K=np.broadcast_to(K, (n, 3, 3)).astype(np.float32),
                prompt=jax.tree_util.tree_map(lambda a: np.asarray(a, np.float32)
                                              if a.dtype != bool else a, stack(out["prompts"])),
                pose=stack(out["poses"]))


def make_batch(cfg, samples) -> TrainBatch:
    """TrainBatch from ``synth_samples``-like data (numpy -> jnp)."""
    tok = get_tokenizer()
    ptok, pmask = tok.encode_prompts(samples["question"], cfg.max_prompt_len)
    ans = tok.encode_answers(samples["answer"])
    tokens = np.concatenate([ptok, ans], 1)
    mask = np.concatenate([pmask, np.ones_like(ans, bool)], 1)
    return TrainBatch(image=jnp.asarray(samples["image"]), tokens=jnp.asarray(tokens),
                      token_mask=jnp.asarray(mask), answer=jnp.asarray(ans),
                      contact_cam=jnp.asarray(samples["contact_cam"]),
                      K=jnp.asarray(samples["K"]),
                      prompt=jax.tree_util.tree_map(jnp.asarray, samples["prompt"]))


def loss_terms(model, batch: TrainBatch, cfg):
    """Per-example ``(total [B], terms)`` of 0.4 L_T + 0.3 L_P + 0.3 L_O (cfg weights)."""
    al = model(batch.image, batch.tokens, batch.token_mask, cfg.max_prompt_len - 1)
    al = al[:, :batch.answer.shape[1]]
    l_t = losses.text_loss(al, batch.answer, jnp.ones(batch.answer.shape, bool))
    d = losses.expected_direction(heads.direction_bin_logits(al))
    l_o = losses.orthogonality_loss(d[:, 0], d[:, 1])
    l_p = losses.projection_loss(d[:, 0], d[:, 1], d[:, 2], batch.contact_cam, batch.K,
                                 batch.prompt)
    return losses.total_loss(l_t, l_p, l_o, w_text=cfg.w_text, w_proj=cfg.w_proj,
                             w_ortho=cfg.w_ortho)


def make_train_step(model, cfg, tx: optax.GradientTransformation):
    """Splits ``model`` by ``cfg.trainable`` and returns ``(step, trainable, frozen, opt)``.

    ``step(trainable, frozen, opt_state, batch) -> (trainable, opt_state, terms)`` is jitted;
    only the trainable state is differentiated and updated.
    """
    graphdef, trainable, frozen = split_trainable(model, cfg.trainable)

    def loss(tr, fr, batch):
        total, terms = loss_terms(nnx.merge(graphdef, tr, fr), batch, cfg)
        return jnp.mean(total), jax.tree_util.tree_map(jnp.mean, terms)

    @jax.jit
    def step(tr, fr, opt_state, batch):
        grads, terms = jax.grad(loss, has_aux=True)(tr, fr, batch)
        updates, opt_state = tx.update(grads, opt_state, tr)
        return optax.apply_updates(tr, updates), opt_state, terms

    return step, trainable, frozen, tx.init(trainable), graphdef
