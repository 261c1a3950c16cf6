"""Converted PartNet-Mobility objects as scenes: GT trials, MJX vs native agreement (CI subset)."""

import jax
import numpy as np
import pytest

from crayon_jax.constants import REASONS
from crayon_jax.sim import config, native, partnet, rollout, samplers

# Five CI objects of five categories, both grasp modes; 16 surface-sampled GT trials each.
# The default suite runs the first two (both grasp modes, 7221's hull normals; each object is
# one ~30 s MJX compile on 2 cores); all five run in the slow target.
AGREE_CASES = [("7221", True), ("40147", False), ("3763", True), ("10040", False),
               ("11700", False)]
DEFAULT_CASES = 2


def _backend_pairs(root, cases):
    """(object, native Outcome, MJX Outcome) per case (the same trials on both engines)."""
    proto = config.get_preset("strict")
    out = []
    for oid, suction in cases:
        asset = partnet.load_asset(root, oid)
        joint = asset.joints[0]["name"]
        sc = partnet.object_scene(asset, joint, suction=suction)
        assert sc.n_pairs > 0 and sc.target_joint == joint
        samples = partnet.link_surface_samples(sc, n=512)
        assert samples.points.shape == (512, 3)
        np.testing.assert_allclose(np.linalg.norm(samples.normals, axis=1), 1.0, atol=1e-6)
        trials = samplers.batch(partnet.surface_trial, jax.random.PRNGKey(0), 16, sc, samples)
        nat = native.make_native_rollout_fn(sc, proto)(trials)
        out.append((oid, nat, rollout.make_rollout_fn(sc, proto)(trials)))
    return out


def _check_agreement(backend_pairs):
    """MJX and native MuJoCo on the same trials of converted objects (16 per object):

    - success agrees on >= 98% of trials (pooled), the reason code on >= 95%;
    - final joint position (dq): within 0.02 (rad or m) on every trial both engines score a
      success (measured max 0.0102 under the default 2:2 contact-pair budget; <= 0.01 with all
      hulls), and within 0.05 on >= 90% of all trials (failed pushes that slip along a part
      are chaotic: measured up to 0.5 on 40147).

    7221 is included on purpose: before ``sim/mjx_patch.py`` fixed MJX's hull normals, MJX
    missed finger penetrations there at t=0 (6 of 16 trials differed).
    """
    succ, reason, dq, both_ok = [], [], [], []
    for oid, nat, mjx_out in backend_pairs:
        s_n, s_m = np.asarray(nat.success), np.asarray(mjx_out.success)
        succ.append(s_n == s_m)
        reason.append(np.asarray(nat.reason) == np.asarray(mjx_out.reason))
        d = np.abs(np.asarray(nat.joint_delta) - np.asarray(mjx_out.joint_delta))
        dq.append(d)
        both_ok.append(d[s_n & s_m])
        assert np.all(np.isfinite(np.asarray(mjx_out.joint_delta))), oid
        assert succ[-1].mean() >= 14 / 16, (oid, [REASONS[i] for i in np.asarray(nat.reason)],
                                            [REASONS[i] for i in np.asarray(mjx_out.reason)])
    succ, reason, dq = map(np.concatenate, (succ, reason, dq))
    both_ok = np.concatenate(both_ok)
    assert succ.mean() >= 0.98, succ.mean()
    assert reason.mean() >= 0.95, reason.mean()
    assert both_ok.size >= 4 * len(backend_pairs) and np.all(both_ok <= 0.02), both_ok
    assert np.mean(dq <= 0.05) >= 0.9, np.sort(dq)


def test_object_scene_backends_agree(ci_converted):
    """``_check_agreement`` on the first DEFAULT_CASES objects (32 trials)."""
    _check_agreement(_backend_pairs(ci_converted[0], AGREE_CASES[:DEFAULT_CASES]))


@pytest.mark.slow
def test_object_scene_backends_agree_all_five(ci_converted):
    """``_check_agreement`` on all five objects (80 trials)."""
    _check_agreement(_backend_pairs(ci_converted[0], AGREE_CASES))


def test_load_asset_errors(ci_converted, tmp_path):
    root, _ = ci_converted
    with pytest.raises(FileNotFoundError, match="run crayon-convert"):
        partnet.load_asset(tmp_path, "7221")
    asset = partnet.load_asset(root, "7221")
    with pytest.raises(KeyError, match="movable joints"):
        partnet.object_scene(asset, "joint_99")
