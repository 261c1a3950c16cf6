"""Answer accuracy of decoded policies (contact within 5 px, directions within 15 deg) and
the number-token initialisation of ``TrainConfig.number_init``."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import nnx

from crayon_jax.model.policy import make_policy_fn, merge_lora, trim_prompt
from crayon_jax.model.tokenizer import get_tokenizer
from crayon_jax.types import Observation

CONTACT_TOL_PX = 5.0
DIR_TOL_DEG = 15.0
DIRECTIONS = ("up", "forward", "move")  # gripper z, gripper y, moving direction


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``[B]`` angle between ``[B, 3]`` vectors (any norm), degrees."""
    na = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1) / np.maximum(na, 1e-12), -1, 1)))


def answer_errors(pred, batch) -> dict[str, np.ndarray]:
    """Per-example errors of decoded answers against the batch's ground truth.

    Args:
      pred: PosePrediction of the batch (``contact_px [B, 2]``, ``up``/``forward``/
        ``move_dir [B, 3]``, camera frame).
      batch: the loader Batch (``contact_px`` and ``pose_cam`` rows 1-3 are the truth).

    Returns:
      ``{"contact_px": [B] pixel distance, "up"/"forward"/"move": [B] degrees}``.
    """
    gt = np.asarray(batch.pose_cam, np.float64)
    out = {"contact_px": np.linalg.norm(np.asarray(pred.contact_px, np.float64)
                                        - np.asarray(batch.contact_px, np.float64), axis=-1)}
    for i, (name, field) in enumerate(zip(DIRECTIONS, ("up", "forward", "move_dir"),
                                          strict=True)):
        out[name] = _angle_deg(np.asarray(getattr(pred, field), np.float64), gt[:, i + 1])
    return out


def accuracy(errors: dict[str, np.ndarray]) -> dict[str, float]:
    """Answer accuracy from ``answer_errors`` (concatenated over valid examples).

    Returns:
      ``contact_acc`` (share within ``CONTACT_TOL_PX``), ``<dir>_acc`` (within
      ``DIR_TOL_DEG``) for up/forward/move, ``all_acc`` (every one of the four at once),
      ``<name>_med`` median errors, and ``n``.
    """
    ok = {"contact": errors["contact_px"] <= CONTACT_TOL_PX}
    ok.update({d: errors[d] <= DIR_TOL_DEG for d in DIRECTIONS})
    out = {f"{k}_acc": float(v.mean()) for k, v in ok.items()}
    out["all_acc"] = float(np.all(np.stack(list(ok.values())), 0).mean())
    out.update({f"{k}_med": float(np.median(v)) for k, v in errors.items()})
    out["n"] = int(errors["contact_px"].size)
    return out


def make_scorer(model):
    """``score(model, batches) -> accuracy dict``, decoding with the eval policy.

    The policy (``make_policy_fn``: LoRA folded, constrained greedy jump decoding, prompt
    trimmed) is compiled once from ``model``'s structure; later calls pass the new params as
    an argument, so periodic validation does not recompile.
    """
    policy = make_policy_fn(model)

    def score(model, batches) -> dict[str, float]:
        state = nnx.split(merge_lora(model))[1]
        tok = get_tokenizer()
        L = model.cfg.max_prompt_len
        errs = []
        for b in batches:
            ptok, pmask = tok.encode_prompts([str(q) for q in b.question], L)
            obs = trim_prompt(Observation(image=jnp.asarray(b.image),
                                          tokens=jnp.asarray(ptok),
                                          token_mask=jnp.asarray(pmask)))
            pred = jax.tree_util.tree_map(np.asarray, policy.jitted(state, obs))
            e = answer_errors(pred, b)
            errs.append({k: v[np.asarray(b.valid)] for k, v in e.items()})
        return accuracy({k: np.concatenate([e[k] for e in errs]) for k in errs[0]})

    return score



def number_features(values: np.ndarray, dim: int) -> np.ndarray:
    """``[n, dim]`` sinusoidal features of integer values (periods 3 to 1000, geometric),
    scaled to unit mean square per row: nearby numbers get nearby vectors."""
    half = dim // 2
    period = np.geomspace(3.0, 1000.0, half)
    ang = np.asarray(values, np.float64)[:, None] * (2 * np.pi / period)
    return (np.sqrt(2.0) * np.concatenate([np.sin(ang), np.cos(ang)], 1)).astype(np.float32)


def init_number_tokens(model) -> None:
    """Sets the number tokens' embedding rows and LM-head columns to ``number_features`` of
    their values (in place).

    Every integer -50..335 is one token (``model.tokenizer``); from a random init the LM must
    learn from data alone that 34 lies between 33 and 35, which the answer needs (a 3D bin is
    about the question's 2D bin times a length ratio). With value features the embedding of
    a number already encodes it and the head scores neighbouring bins alike.
    """
    tok = get_tokenizer()
    values = np.arange(tok.number_value(tok.num_offset),
                       tok.number_value(tok.num_end))
    ids = np.arange(tok.num_offset, tok.num_end)
    D = model.cfg.lm_dim
    f = number_features(values, D)
    emb = model.lm["embed"]
    emb.set_value(emb.get_value().at[ids].set(f))
    k = model.lm["head"].kernel
    k.set_value(k.get_value().at[:, ids].set(f.T / np.sqrt(D)))
