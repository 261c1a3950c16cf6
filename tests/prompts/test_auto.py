"""Automatic prompts: mask contact, 32 candidates, the learned scorer learns a learnable rule."""

import jax
import numpy as np
import pytest

from crayon_jax.prompts import auto


def test_contact_from_mask_box_centre_snapped_to_mask():
    m = np.zeros((50, 50), bool)
    m[10:20, 10:40] = True  # the box centre (15, 25) lies on the mask
    np.testing.assert_allclose(auto.contact_from_mask(m), [15.5, 25.5])
    ell = np.zeros((50, 50), bool)
    ell[10:40, 10:14] = True
    ell[36:40, 10:40] = True  # L shape: box centre (25, 25) is off the mask
    c = auto.contact_from_mask(ell)
    r, col = np.floor(c).astype(int)
    assert ell[r, col]
    assert np.hypot(c[0] - 25, c[1] - 25) < 12.5
    with pytest.raises(ValueError, match="empty part mask"):
        auto.contact_from_mask(np.zeros((5, 5), bool))


def test_candidates_and_features():
    d = auto.candidate_directions()
    assert d.shape == (32, 2)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0, atol=1e-12)
    assert auto.nearest_candidate(np.array([0.0, 5.0])) == 0  # +col
    assert auto.nearest_candidate(np.array([5.0, 0.0])) == 8  # +row, 90 deg
    depth = np.fromfunction(lambda r, c: 5.0 + 0.002 * c, (64, 64))
    K = np.array([[532.8, 0, 32], [0, 532.8, 32], [0, 0, 1.0]])
    mask = np.zeros((64, 64), bool)
    mask[20:40, 10:50] = True
    f = auto.candidate_features(depth, K, mask, np.array([30.5, 30.5]))
    assert f.shape == (32, auto.N_FEATURES) and np.isfinite(f).all()


def test_scorer_learns_a_learnable_rule_better_than_chance():
    # Synthetic: the right candidate is the one best aligned with a random "normal" (feature 4
    # is cos(d, n_img)); a scorer that cannot learn stays at 1/32.
    rng = np.random.default_rng(0)
    n = 256
    ang = rng.uniform(0, 2 * np.pi, n)
    nu = np.stack([np.sin(ang), np.cos(ang)], -1)
    d = auto.candidate_directions()
    feats = np.zeros((n, 32, auto.N_FEATURES), np.float32)
    feats[:, :, 0], feats[:, :, 1] = d[:, 0], d[:, 1]
    feats[:, :, 4] = nu @ d.T
    feats[:, :, 5] = np.abs(nu @ d.T)
    target = auto.nearest_candidate(nu)
    tr = {s: target[:192] for s in auto.STROKES}
    ms = {s: np.ones(192, bool) for s in auto.STROKES}
    params, hist = auto.train_scorer(jax.random.PRNGKey(0), feats[:192], tr, ms,
                                     auto.ScorerConfig(steps=150))
    assert hist["up"][1] < 0.6 * hist["up"][0]
    pick = np.asarray(auto.score(params["up"], feats[192:]).argmax(-1))
    err = np.abs((pick - target[192:] + 16) % 32 - 16)
    assert np.mean(err <= 1) > 0.9



def test_scorer_arrays_round_trip():
    params = auto.init_scorer(jax.random.PRNGKey(3))
    back, meta = auto.scorer_from_arrays(auto.scorer_to_arrays(params, {"train_ids": ["7221"]}))
    assert meta == {"train_ids": ["7221"]}
    f = np.random.default_rng(0).normal(size=(2, auto.N_CANDIDATES, auto.N_FEATURES))
    for s in auto.STROKES:
        np.testing.assert_array_equal(auto.score(back[s], f), auto.score(params[s], f))
    with pytest.raises(ValueError, match="not an auto-prompt scorer"):
        auto.scorer_from_arrays({"x": np.zeros(2)})


def test_batched_prompter_equals_per_view_and_flags_empty_masks():
    scorer = auto.init_scorer(jax.random.PRNGKey(3))
    rng = np.random.default_rng(0)
    K = np.array([[532.8, 0, 32], [0, 532.8, 32], [0, 0, 1.0]])
    depths, masks = [], []
    for i in range(3):  # tilted planes, different boxes; view 1 shows no part
        r0, c0 = 10 + 5 * i, 8 + 7 * i
        depths.append(np.fromfunction(lambda r, c, i=i: 4.0 + 0.003 * (i + 1) * c - 0.002 * r,
                                      (64, 64)) + 1e-4 * rng.standard_normal((64, 64)))
        m = np.zeros((64, 64), bool)
        if i != 1:
            m[r0:r0 + 12, c0:c0 + 20 + 4 * i] = True
        masks.append(m)
    pr, seen = auto.make_auto_prompter(scorer)(np.stack(depths), np.stack([K] * 3),
                                               np.stack(masks))
    assert seen.tolist() == [True, False, True]
    for i in (0, 2):
        one = auto.auto_prompt(scorer, depths[i], K, masks[i])
        for k in ("contact_px", "up_px", "forward_px", "move_px", "valid"):
            np.testing.assert_array_equal(np.asarray(getattr(pr, k))[i],
                                          np.asarray(getattr(one, k)))
        np.testing.assert_allclose(np.linalg.norm(pr.up_px[i]), 10.0, rtol=1e-6)
    np.testing.assert_array_equal(pr.contact_px[1], 0.0)
    with pytest.raises(ValueError, match="empty part mask"):
        auto.auto_prompt(scorer, depths[1], K, masks[1])
