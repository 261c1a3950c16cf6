"""Noise injection on 2D directional prompts: magnitudes, exact contact, jit/vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax.prompts import noise
from crayon_jax.types import Prompt


def _prompts(n):
    k = jax.random.split(jax.random.PRNGKey(0), 4)
    return Prompt(contact_px=jax.random.uniform(k[0], (n, 2), maxval=336.0),
                  up_px=jax.random.normal(k[1], (n, 2)) * 10,
                  forward_px=jax.random.normal(k[2], (n, 2)) * 10,
                  move_px=jax.random.normal(k[3], (n, 2)) * 10,
                  valid=jnp.ones((n, 4), bool))


def test_perp_offset_is_10_to_40_percent_and_length_kept():
    pr = _prompts(4000)
    out = jax.jit(noise.perturb_prompt)(jax.random.PRNGKey(1), pr)
    np.testing.assert_array_equal(out.contact_px, pr.contact_px)  # contact exact
    np.testing.assert_array_equal(out.valid, pr.valid)
    for name in ("up_px", "forward_px", "move_px"):
        v, w = np.asarray(getattr(pr, name)), np.asarray(getattr(out, name))
        n = np.linalg.norm(v, axis=-1)
        np.testing.assert_allclose(np.linalg.norm(w, axis=-1), n, rtol=1e-4)
        # turn angle atan(u) with u in [0.1, 0.4]: 5.71 .. 21.80 degrees, both signs
        cross = v[:, 0] * w[:, 1] - v[:, 1] * w[:, 0]
        ang = np.degrees(np.arctan2(cross, np.sum(v * w, -1)))
        u = np.tan(np.radians(np.abs(ang)))
        assert u.min() >= 0.1 - 1e-3 and u.max() <= 0.4 + 1e-3
        assert 0.45 < np.mean(ang > 0) < 0.55
        assert abs(np.mean(u) - 0.25) < 0.01  # uniform on [0.1, 0.4]


def test_component_mode_scales_each_component():
    v = jnp.array([[3.0, -4.0]] * 2000)
    w = np.asarray(noise.perturb_vector(jax.random.PRNGKey(2), v, mode="component"))
    ratio = np.abs(w / np.asarray(v) - 1.0)
    assert ratio.min() >= 0.1 - 1e-6 and ratio.max() <= 0.4 + 1e-6
    assert np.std(w[:, 0] / w[:, 1]) > 0.05  # the direction changes, not only the length


def test_vmap_matches_loop_and_bad_mode():
    pr = _prompts(3)
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    batched = jax.vmap(noise.perturb_prompt)(keys, pr)
    for i in range(3):
        one = noise.perturb_prompt(keys[i], jax.tree_util.tree_map(lambda x, i=i: x[i], pr))
        np.testing.assert_allclose(batched.up_px[i], one.up_px, rtol=1e-6)
    with pytest.raises(ValueError, match="unknown noise mode"):
        noise.perturb_vector(keys[0], pr.up_px, mode="scale")
