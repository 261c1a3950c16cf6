"""Actionability map on the fixture drawer (native backend)."""


import os

import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from crayon_jax import geometry
from crayon_jax.data import actionability, candidates
from crayon_jax.sim import config, fixtures, native
from crayon_jax.sim.render import SceneRenderer


@pytest.mark.skipif(os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"),
                    reason="renders: needs libEGL (.ci/setup installs it)")
def test_drawer_map():
    fx = fixtures.make_fixture("cabinet")
    scene = fx.make_scene("drawer_slide")
    q = np.zeros(scene.n_obj_q)
    cam = geometry.make_camera(5.0, jnp.deg2rad(15.0), jnp.deg2rad(35.0))
    r = SceneRenderer(scene)
    rgb, depth, seg = r.render_all(q, cam)
    r.close()
    fn = native.make_native_rollout_fn(scene, config.get_preset("strict"))
    amap = actionability.actionability_map(fn, scene, q, cam, depth, seg, stride=6, samples=2,
                                           batch=256)
    good = candidates.target_pixels(scene, depth, seg)
    sampled = np.isfinite(amap.rate)
    assert sampled.sum() == len(amap.pixels) > 20
    assert np.all(good[sampled])  # only the drawer's visible pixels
    assert amap.success.shape == amap.reason.shape == (len(amap.pixels), 2)
    # The map is the per-pixel mean of the trials run there, and NaN where none ran.
    r, c = amap.pixels[:, 0], amap.pixels[:, 1]
    np.testing.assert_array_equal(amap.rate[r, c], amap.success.mean(1))
    assert np.isnan(amap.rate).sum() == amap.rate.size - len(amap.pixels)
    # Pulling the closed drawer works from some pixels, not from all, and those are the ones
    # at the handle: successful pixels lie nearer the handle bar's projection than failed ones.
    assert 0 < amap.success.sum() < amap.success.size
    m = scene.mj_model
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    h = fx.handles["drawer_slide"]
    b = scene.target_body
    bar = d.xpos[b] + d.xmat[b].reshape(3, 3) @ (np.asarray(h.center) * scene.scale)
    bar_px, _ = geometry.project(jnp.asarray(bar, jnp.float32), cam)
    dist = np.linalg.norm(amap.pixels + 0.5 - np.asarray(bar_px), axis=1)
    won = amap.success.any(1)
    # measured: median 13.6 px (successes) vs 25.8 px (failures); some succeed on the front edge
    assert np.median(dist[won]) < 0.75 * np.median(dist[~won]), (dist[won], dist[~won])
    img = actionability.overlay(rgb, amap)
    assert img.shape == rgb.shape and not np.array_equal(img, rgb)
    with pytest.raises(ValueError, match="not visible"):
        actionability.actionability_map(fn, scene, q, cam, depth, np.full_like(seg, -1))

