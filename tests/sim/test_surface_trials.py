"""GT surface trials compile once per batch size, not once per scene (issue 21)."""

import jax
import numpy as np
import pytest
from synth_assets import BOX, count_compiles, write_hinge_asset

from crayon_jax.sim import partnet


def _scene_trials(asset, scale, suction, n=16, seed=0):
    sc = partnet.object_scene(asset, "hinge", scale=scale, suction=suction)
    smp = partnet.link_surface_samples(sc, n=256, seed=seed)
    tr = partnet.surface_trials(jax.random.PRNGKey(seed), sc, smp, n, settle_steps=20)
    return sc, jax.block_until_ready(tr)


def test_two_scenes_of_one_structure_compile_once(tmp_path):
    door = write_hinge_asset(tmp_path, dict(panel=BOX + [0, 0, 0.1]), oid="door")
    other = write_hinge_asset(tmp_path, dict(a=BOX + [0, 0, 0.1], b=BOX + [0.0, 0.0, 0.4]),
                              oid="door2")
    with count_compiles() as first:
        _scene_trials(door, 1.0, False)
    assert first() > 0  # the counter sees the samplers' compiles
    # another scale, the suction mode, another object: same batch and sample sizes
    for asset, scale, suction in ((door, 0.8, False), (door, 1.1, True), (other, 0.9, False)):
        with count_compiles() as again:
            sc, tr = _scene_trials(asset, scale, suction, seed=1)
        assert again() == 0, (asset.object_id, scale, suction)
        assert tr.pose.contact.shape == (16, 3) and np.isfinite(tr.pose.contact).all()
        # the trials are the scene's: contacts on its target link's surface (within 1 mm)
        d = np.asarray(tr.pose.contact)
        np.testing.assert_allclose(np.linalg.norm(tr.pose.up, axis=1), 1.0, atol=1e-5)
        assert np.all(np.abs(d).max(axis=1) < 1.0 * scale)
        lo, hi = sc.target_range
        q = np.asarray(tr.object_qpos)[:, 0]
        assert np.all((q >= lo - 1e-6) & (q <= hi + 1e-6))


@pytest.mark.slow  # the per-scene reference program alone compiles for ~28 s on 2 cores
def test_batched_trials_equal_the_per_scene_program(tmp_path):
    """The shared program gives the trials of the per-scene one (float32 kinematics apart)."""
    asset = write_hinge_asset(tmp_path, dict(panel=BOX + [0, 0, 0.1]), oid="door")
    sc = partnet.object_scene(asset, "hinge", scale=0.9)
    smp = partnet.link_surface_samples(sc, n=256)
    key = jax.random.PRNGKey(3)
    tr = partnet.surface_trials(key, sc, smp, 8, settle_steps=0)
    _, kt = jax.random.split(key)
    ref = jax.vmap(lambda k, s, q: partnet.surface_trial(k, sc, smp, s, qpos=q))(
        jax.random.split(kt, 8), tr.task_sign, tr.object_qpos)
    for a, b in zip(jax.tree_util.tree_leaves(tr), jax.tree_util.tree_leaves(ref), strict=True):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), atol=2e-6)
