"""Actionability map on the fixture drawer (native backend)."""


import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax import geometry
from crayon_jax.data import actionability, labels
from crayon_jax.sim import config, fixtures, native
from crayon_jax.sim.render import SceneRenderer


def test_drawer_map():
    scene = fixtures.make_fixture("cabinet").make_scene("drawer_slide")
    q = np.zeros(scene.n_obj_q)
    cam = geometry.make_camera(5.0, jnp.deg2rad(15.0), jnp.deg2rad(35.0))
    r = SceneRenderer(scene)
    rgb, depth, seg = r.render_all(q, cam)
    r.close()
    fn = native.make_native_rollout_fn(scene, config.get_preset("strict"))
    amap = actionability.actionability_map(fn, scene, q, cam, depth, seg, stride=6, samples=2,
                                           batch=256)
    good = labels.target_pixels(scene, depth, seg)
    sampled = np.isfinite(amap.rate)
    assert sampled.sum() == len(amap.pixels) > 20
    assert np.all(good[sampled])  # only the drawer's visible pixels
    assert amap.success.shape == amap.reason.shape == (len(amap.pixels), 2)
    assert np.all((amap.rate[sampled] >= 0) & (amap.rate[sampled] <= 1))
    # Pulling the closed drawer works from some pixels (the handle), not from all.
    assert 0 < amap.success.sum() < amap.success.size
    img = actionability.overlay(rgb, amap)
    assert img.shape == rgb.shape and not np.array_equal(img, rgb)
    with pytest.raises(ValueError, match="not visible"):
        actionability.actionability_map(fn, scene, q, cam, depth, np.full_like(seg, -1))

