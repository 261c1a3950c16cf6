"""Noise on 2D directional prompts for the tolerance study (contact kept exact; pure jnp)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from crayon_jax.types import Prompt

MODES = ("perp", "component")


def perturb_vector(key: jax.Array, v: jax.Array, low: float = 0.1, high: float = 0.4,
                   mode: str = "perp") -> jax.Array:
    """Perturbs 2D vectors by ``low``-``high`` (10-40 %) of their value.

    ``perp`` (default): ``v' = |v| * normalize(v + s * u * |v| * R90(v / |v|))`` with
    ``u ~ U(low, high)``, ``s = +-1`` equiprobable and ``R90`` the 90-degree rotation: an offset
    of exactly ``u |v|`` across the vector, so the length is kept and the direction turns by
    ``atan(u)`` (5.7-21.8 degrees for 10-40 %).

    ``component``: ``v'_i = v_i * (1 + s_i * u_i)`` with independent ``u_i ~ U(low, high)`` and
    signs per component: the released-code guess (reference/released_code.md §6) applied per
    component, since one common factor would leave a direction unchanged. The turn then depends
    on the vector (none for axis-aligned vectors).

    Args:
      key: PRNG key.
      v: ``[..., 2]`` vectors (any 2D order; zero vectors stay zero).
      low, high: relative magnitude range.
      mode: "perp" or "component".

    Returns:
      ``[..., 2]`` perturbed vectors.
    """
    if mode not in MODES:
        raise ValueError(f"unknown noise mode {mode!r}; expected one of {MODES}")
    ku, ks = jax.random.split(key)
    if mode == "perp":
        shape = v.shape[:-1] + (1,)
        u = jax.random.uniform(ku, shape, minval=low, maxval=high)
        s = jnp.where(jax.random.bernoulli(ks, 0.5, shape), 1.0, -1.0)
        n = jnp.linalg.norm(v, axis=-1, keepdims=True)
        perp = jnp.stack([-v[..., 1], v[..., 0]], -1)
        w = v + s * u * perp  # |perp| = |v|, so the offset is u |v|
        return w * n / jnp.maximum(jnp.linalg.norm(w, axis=-1, keepdims=True), 1e-12)
    u = jax.random.uniform(ku, v.shape, minval=low, maxval=high)
    s = jnp.where(jax.random.bernoulli(ks, 0.5, v.shape), 1.0, -1.0)
    return v * (1.0 + s * u)


def perturb_prompt(key: jax.Array, prompt: Prompt, low: float = 0.1, high: float = 0.4,
                   mode: str = "perp") -> Prompt:
    """Prompt with its up/forward/move offsets perturbed (``perturb_vector``); the contact
    and ``valid`` are unchanged. Batched prompts get independent draws per element."""
    k1, k2, k3 = jax.random.split(key, 3)
    return prompt.replace(up_px=perturb_vector(k1, prompt.up_px, low, high, mode),
                          forward_px=perturb_vector(k2, prompt.forward_px, low, high, mode),
                          move_px=perturb_vector(k3, prompt.move_px, low, high, mode))
