"""Training losses L_T, L_O, L_P and their weighted total: pure, unreduced (per example).

Differences from the released code (``reference/released_code.md`` §3 and bugs 1-3): the
auxiliary losses are computed from the EXPECTED direction under each component's bin
distribution (softmax over the 100 bin tokens times the bin centres), so gradients reach the
logits; L_O is ``cos^2`` (zero when orthogonal; the released ``1 - ((cos + 1) / 2)^2`` rewards
parallel axes); L_P projects with ``geometry.stroke_vector``, the same function that draws the
prompt strokes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from crayon_jax import constants, geometry
from crayon_jax.prompts import templates
from crayon_jax.types import Prompt

_EPS = 1e-8


def text_loss(logits: jax.Array, targets: jax.Array, mask: jax.Array) -> jax.Array:
    """L_T: masked token cross-entropy, averaged over each example's masked tokens.

    Args:
      logits: ``[..., T, V]``.
      targets: ``[..., T]`` int token ids.
      mask: ``[..., T]`` (bool or float weights); 0 excludes a token.

    Returns:
      ``[...]`` mean CE over the example's masked tokens (0 where the mask is empty).
    """
    logp = jax.nn.log_softmax(logits.astype(jnp.float32), axis=-1)
    nll = -jnp.take_along_axis(logp, targets[..., None].astype(jnp.int32), axis=-1)[..., 0]
    m = mask.astype(jnp.float32)
    return jnp.sum(nll * m, -1) / jnp.maximum(jnp.sum(m, -1), 1.0)


def expected_direction(bin_logits: jax.Array) -> jax.Array:
    """Expected component values under bin distributions.

    Args:
      bin_logits: ``[..., 100]`` logits of the bin tokens -50..49 (in order).

    Returns:
      ``[...]`` sum_b softmax(logits)_b * centre_b, centre_b = (b + 0.5) * 0.02. For a
      direction, pass ``[..., 3, 100]`` and get ``[..., 3]`` (not normalised).
    """
    centres = jnp.asarray(templates.bin_centers(), jnp.float32)
    return jnp.sum(jax.nn.softmax(bin_logits.astype(jnp.float32), -1) * centres, -1)


def _cos(a: jax.Array, b: jax.Array) -> jax.Array:
    na = jnp.sqrt(jnp.sum(a * a, -1) + _EPS)
    nb = jnp.sqrt(jnp.sum(b * b, -1) + _EPS)
    return jnp.sum(a * b, -1) / (na * nb)


def orthogonality_loss(up: jax.Array, left: jax.Array) -> jax.Array:
    """L_O = cos^2(up, left): 0 at 90 deg, 0.5 at 45 deg, 1 when (anti)parallel.

    Args:
      up: gripper z ``[..., 3]``; left: gripper y ``[..., 3]`` (any norm).

    Returns:
      ``[...]``.
    """
    return _cos(up, left) ** 2


def stroke_cos_loss(direction_cam: jax.Array, contact_cam: jax.Array, K: jax.Array,
                    stroke_px: jax.Array) -> jax.Array:
    """``1 - cos`` between a 3D direction's projected stroke and a drawn 2D stroke.

    Args:
      direction_cam: signed stroke direction ``[..., 3]`` (e.g. ``-z`` for the red stroke).
      contact_cam: contact point P ``[..., 3]`` (camera frame).
      K: intrinsics ``[..., 3, 3]``.
      stroke_px: drawn stroke offset (drow, dcol) ``[..., 2]``.

    Returns:
      ``[...]`` in [0, 2].
    """
    proj = geometry.stroke_vector(contact_cam, direction_cam, K, constants.STROKE_LENGTH_M)
    return 1.0 - _cos(proj, stroke_px)


def projection_loss(up: jax.Array, left: jax.Array, move: jax.Array | None,
                    contact_cam: jax.Array, K: jax.Array, prompt: Prompt) -> jax.Array:
    """L_P: projection consistency of predicted 3D directions with the 2D prompt strokes.

    Red = ``-up``, green = ``-left``, yellow = ``+move`` (as ``prompts.draw``). Each present
    stroke (``prompt.valid[..., 1:]``; callers clear strokes the prompt level does not show)
    contributes ``1 - cos``; the loss is their mean (0 when none is present).

    Args:
      up, left: predicted gripper z and y ``[..., 3]`` (camera frame).
      move: predicted moving direction ``[..., 3]`` or None to skip the yellow term.
      contact_cam: contact point ``[..., 3]`` (camera frame).
      K: ``[..., 3, 3]``.
      prompt: Prompt (``up_px``, ``forward_px``, ``move_px`` ``[..., 2]``, ``valid [..., 4]``).

    Returns:
      ``[...]``.
    """
    terms = [stroke_cos_loss(-up, contact_cam, K, prompt.up_px),
             stroke_cos_loss(-left, contact_cam, K, prompt.forward_px)]
    valid = [prompt.valid[..., 1], prompt.valid[..., 2]]
    if move is not None:
        terms.append(stroke_cos_loss(move, contact_cam, K, prompt.move_px))
        valid.append(prompt.valid[..., 3])
    t = jnp.stack(terms, -1)
    v = jnp.stack(valid, -1).astype(jnp.float32)
    return jnp.sum(t * v, -1) / jnp.maximum(jnp.sum(v, -1), 1.0)


def total_loss(l_text: jax.Array, l_proj: jax.Array, l_ortho: jax.Array, *, w_text: float,
               w_proj: float, w_ortho: float) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Weighted sum ``w_text L_T + w_proj L_P + w_ortho L_O`` (paper: 0.4, 0.3, 0.3).

    Returns:
      total ``[...]`` and the terms ``{"total", "text", "proj", "ortho"}`` (each ``[...]``),
      for logging.
    """
    total = w_text * l_text + w_proj * l_proj + w_ortho * l_ortho
    return total, {"total": total, "text": l_text, "proj": l_proj, "ortho": l_ortho}
