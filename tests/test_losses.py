"""Losses: hand-worked values, batched = stacked single, jit, gradients to the logits."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax import geometry, losses
from crayon_jax.prompts import draw, templates
from crayon_jax.types import Pose, Prompt

# A simple camera: f = 100 px, principal point (50, 50); contact P on the optical axis at 1 m.
K = jnp.array([[100.0, 0.0, 50.0], [0.0, 100.0, 50.0], [0.0, 0.0, 1.0]])
P = jnp.array([0.0, 0.0, 1.0])


def _prompt(up_px, fwd_px, move_px, valid=(True, True, True, True)):
    f = lambda v: jnp.asarray(v, jnp.float32)  # noqa: E731
    return Prompt(contact_px=f([50.0, 50.0]), up_px=f(up_px), forward_px=f(fwd_px),
                  move_px=f(move_px), valid=jnp.asarray(valid))


def test_orthogonality_hand_worked():
    x, y = jnp.array([1.0, 0, 0]), jnp.array([0, 1.0, 0])
    d45 = jnp.array([1.0, 1.0, 0]) / jnp.sqrt(2.0)
    # cos^2: 90 deg -> 0, 0 deg -> 1, 180 deg -> 1, 45 deg -> 0.5; scale-invariant
    np.testing.assert_allclose(losses.orthogonality_loss(x, y), 0.0, atol=1e-7)
    np.testing.assert_allclose(losses.orthogonality_loss(x, 3 * x), 1.0, atol=1e-6)
    np.testing.assert_allclose(losses.orthogonality_loss(x, -x), 1.0, atol=1e-6)
    np.testing.assert_allclose(losses.orthogonality_loss(x, 5 * d45), 0.5, atol=1e-6)


def test_projection_hand_worked():
    # up z = (-1, 0, 0): the red stroke is drawn toward -z = +x: P + 0.13 x projects to
    # col 50 + 100 * 0.13 = 63, row 50 -> offset (drow, dcol) = (0, 13).
    up = jnp.array([-1.0, 0.0, 0.0])
    # left y = (0, -1, 0): green toward -y = +y_cam (down): offset (13, 0).
    left = jnp.array([0.0, -1.0, 0.0])
    move = jnp.array([0.0, 1.0, 0.0])  # yellow toward +M = down: (10, 0) after scaling
    at_0 = _prompt([0.0, 13.0], [13.0, 0.0], [10.0, 0.0])
    np.testing.assert_allclose(losses.projection_loss(up, left, move, P, K, at_0), 0.0,
                               atol=1e-6)
    # 90 deg on every stroke: 1 - cos = 1
    at_90 = _prompt([13.0, 0.0], [0.0, 13.0], [0.0, -10.0])
    np.testing.assert_allclose(losses.projection_loss(up, left, move, P, K, at_90), 1.0,
                               atol=1e-6)
    # 45 deg: 1 - 1/sqrt(2)
    at_45 = _prompt([5.0, 5.0], [7.0, 7.0], [3.0, -3.0])
    np.testing.assert_allclose(losses.projection_loss(up, left, move, P, K, at_45),
                               1 - 1 / np.sqrt(2), atol=1e-6)
    # opposite stroke: 2; invalid strokes are excluded from the mean
    opp = _prompt([0.0, -13.0], [13.0, 0.0], [10.0, 0.0], valid=(True, True, True, False))
    np.testing.assert_allclose(losses.projection_loss(up, left, move, P, K, opp), 1.0,
                               atol=1e-6)  # (2 + 0) / 2
    np.testing.assert_allclose(losses.projection_loss(up, left, None, P, K, at_90), 1.0,
                               atol=1e-6)


def test_text_loss_hand_worked():
    # uniform logits over V = 4 -> CE = log 4 per token; masked tokens excluded
    logits = jnp.zeros((3, 4))
    np.testing.assert_allclose(losses.text_loss(logits, jnp.array([0, 1, 2]),
                                                jnp.array([1, 1, 0])), np.log(4), rtol=1e-6)
    peaked = jnp.array([[0.0, 0.0, 10.0, 0.0]])
    want = -jax.nn.log_softmax(peaked)[0, 2]
    np.testing.assert_allclose(losses.text_loss(peaked, jnp.array([2]), jnp.array([True])),
                               want, rtol=1e-6)
    assert losses.text_loss(logits, jnp.array([0, 1, 2]), jnp.zeros(3)) == 0.0


def test_expected_direction():
    centres = templates.bin_centers()
    # a one-hot-like bin distribution gives that bin's centre; uniform gives the mean (0)
    lg = jnp.full((100,), -1e9).at[75].set(0.0)
    np.testing.assert_allclose(losses.expected_direction(lg), centres[75], rtol=1e-6)
    np.testing.assert_allclose(losses.expected_direction(jnp.zeros(100)), 0.0, atol=1e-6)
    assert losses.expected_direction(jnp.zeros((2, 3, 3, 100))).shape == (2, 3, 3)


def test_projection_zero_on_drawn_prompt():
    """L_P = 0 for the exact directions that drew a prompt (prompts.draw.prompt_from_pose)."""
    rng = np.random.default_rng(1)
    cam = geometry.make_camera(jnp.array(5.0), jnp.array(0.3), jnp.array(0.7))
    for _ in range(5):
        z = rng.normal(size=3)
        z /= np.linalg.norm(z)
        y = np.cross(z, rng.normal(size=3))
        y /= np.linalg.norm(y)
        m = rng.normal(size=3)
        pose = Pose(contact=jnp.asarray(rng.uniform(-0.3, 0.3, 3)), up=jnp.asarray(z),
                    forward=jnp.asarray(y), move_dir=jnp.asarray(m / np.linalg.norm(m)))
        prompt = draw.prompt_from_pose(pose, cam)
        pc = geometry.world_to_cam(pose.contact, cam)
        d = lambda v: geometry.dirs_world_to_cam(v, cam)  # noqa: E731
        lp = losses.projection_loss(d(pose.up), d(pose.forward), d(pose.move_dir), pc, cam.K,
                                    prompt)
        np.testing.assert_allclose(lp, 0.0, atol=1e-5)
        # and a wrong direction is penalised
        assert losses.projection_loss(-d(pose.up), d(pose.forward), None, pc, cam.K,
                                      prompt) > 0.5


def test_projection_uses_geometry_stroke_vector(monkeypatch):
    """Prompt drawing and L_P project through the one ``geometry.stroke_vector``: swapped for
    another projection (the stroke turned 90 degrees), both follow it, so L_P of the drawing
    directions stays 0; a second copy of the projection in either would make it 1 per stroke
    (cos 90 deg = 0)."""
    real = geometry.stroke_vector

    def turned(*a):
        v = real(*a)
        return jnp.stack([-v[..., 1], v[..., 0]], -1)

    monkeypatch.setattr(geometry, "stroke_vector", turned)
    cam = geometry.make_camera(jnp.array(5.0), jnp.array(0.3), jnp.array(0.7))
    pose = Pose(contact=jnp.array([0.1, -0.2, 0.3]), up=jnp.array([0.0, 0.6, -0.8]),
                forward=jnp.array([1.0, 0.0, 0.0]), move_dir=jnp.array([0.0, 0.8, 0.6]))
    prompt = draw.prompt_from_pose(pose, cam)
    pc = geometry.world_to_cam(pose.contact, cam)
    d = lambda v: geometry.dirs_world_to_cam(v, cam)  # noqa: E731
    np.testing.assert_allclose(prompt.up_px, turned(pc, -d(pose.up), cam.K, 0.13), atol=1e-5)
    lp = losses.projection_loss(d(pose.up), d(pose.forward), d(pose.move_dir), pc, cam.K, prompt)
    np.testing.assert_allclose(lp, 0.0, atol=1e-5)
    monkeypatch.setattr(geometry, "stroke_vector", real)  # the drawing no longer matches
    lp_real = losses.projection_loss(d(pose.up), d(pose.forward), d(pose.move_dir), pc, cam.K,
                                     prompt)
    np.testing.assert_allclose(lp_real, 1.0, atol=1e-4)


@pytest.mark.parametrize("name", ["ortho", "proj", "text"])
def test_batched_equals_stacked_and_jit(name):
    rng = np.random.default_rng(2)
    B = 5
    up, left, move = (jnp.asarray(rng.normal(size=(B, 3)), jnp.float32) for _ in range(3))
    pc = jnp.asarray(np.c_[rng.normal(size=(B, 2)) * 0.2, rng.uniform(1, 2, B)], jnp.float32)
    Ks = jnp.broadcast_to(K, (B, 3, 3))
    pr = Prompt(contact_px=jnp.zeros((B, 2)), up_px=jnp.asarray(rng.normal(size=(B, 2))),
                forward_px=jnp.asarray(rng.normal(size=(B, 2))),
                move_px=jnp.asarray(rng.normal(size=(B, 2))),
                valid=jnp.asarray(rng.random((B, 4)) > 0.3))
    logits = jnp.asarray(rng.normal(size=(B, 7, 11)), jnp.float32)
    tg = jnp.asarray(rng.integers(0, 11, (B, 7)))
    mk = jnp.asarray(rng.random((B, 7)) > 0.3)
    fns = {
        "ortho": (losses.orthogonality_loss, (up, left)),
        "proj": (losses.projection_loss, (up, left, move, pc, Ks, pr)),
        "text": (losses.text_loss, (logits, tg, mk)),
    }
    fn, args = fns[name]
    batched = fn(*args)
    assert batched.shape == (B,)
    single = jnp.stack([fn(*jax.tree_util.tree_map(lambda a, i=i: a[i], args))
                        for i in range(B)])
    np.testing.assert_allclose(batched, single, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(jax.jit(fn)(*args), batched, rtol=1e-5, atol=1e-6)


def test_grads_reach_logits_finite_under_jit():
    rng = np.random.default_rng(3)
    B = 4
    bin_logits = jnp.asarray(rng.normal(size=(B, 3, 3, 100)), jnp.float32)
    pc = jnp.tile(P, (B, 1))
    Ks = jnp.broadcast_to(K, (B, 3, 3))
    pr = Prompt(contact_px=jnp.zeros((B, 2)), up_px=jnp.asarray(rng.normal(size=(B, 2))),
                forward_px=jnp.asarray(rng.normal(size=(B, 2))),
                move_px=jnp.asarray(rng.normal(size=(B, 2))), valid=jnp.ones((B, 4), bool))

    def aux(bl):
        d = losses.expected_direction(bl)
        lo = losses.orthogonality_loss(d[:, 0], d[:, 1])
        lp = losses.projection_loss(d[:, 0], d[:, 1], d[:, 2], pc, Ks, pr)
        return lo, lp

    g_o = jax.jit(jax.grad(lambda bl: aux(bl)[0].sum()))(bin_logits)
    g_p = jax.jit(jax.grad(lambda bl: aux(bl)[1].sum()))(bin_logits)
    for g in (g_o, g_p):
        assert np.all(np.isfinite(g)) and np.abs(g).max() > 1e-6
    # L_O depends on z and y only; L_P also on the moving direction
    assert np.abs(g_o[:, 2]).max() == 0 and np.abs(g_o[:, :2]).max() > 0
    assert np.abs(g_p[:, 2]).max() > 0
    # the total's gradient is finite, and each term is logged
    tl = jnp.asarray(rng.normal(size=(B, 68, 512)), jnp.float32)

    def total(bl, tl):
        lo, lp = aux(bl)
        lt = losses.text_loss(tl, jnp.zeros((B, 68), jnp.int32), jnp.ones((B, 68)))
        t, terms = losses.total_loss(lt, lp, lo, w_text=0.4, w_proj=0.3, w_ortho=0.3)
        return t.sum(), terms

    (val, terms), grads = jax.jit(jax.value_and_grad(total, (0, 1), has_aux=True))(bin_logits,
                                                                                   tl)
    assert set(terms) == {"total", "text", "proj", "ortho"}
    np.testing.assert_allclose(terms["total"], 0.4 * terms["text"] + 0.3 * terms["proj"]
                               + 0.3 * terms["ortho"], rtol=1e-6)
    assert all(np.all(np.isfinite(g)) for g in grads)


def test_degenerate_inputs_finite():
    # zero vectors (uniform bin distributions) must not produce NaNs
    z = jnp.zeros(3)
    assert np.isfinite(losses.orthogonality_loss(z, z))
    g = jax.grad(lambda v: losses.orthogonality_loss(v, jnp.array([1.0, 0, 0])))(z)
    assert np.all(np.isfinite(g))
