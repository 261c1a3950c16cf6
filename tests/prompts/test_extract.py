"""Prompt extraction: hand-worked prompts, bad inputs, and round trips on renders of shared
objects (protocol and hand-drawn-style strokes)."""

import math
import os
import re
import subprocess
import sys

import jax.numpy as jnp
import llvmlite.binding as llvm
import numba
import numpy as np
import pytest

from crayon_jax import constants, geometry
from crayon_jax.eval import extraction
from crayon_jax.prompts import draw, extract
from crayon_jax.types import Camera, Pose, Prompt

F = constants.FOCAL_PX
needs_gl = pytest.mark.skipif(os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"),
                              reason="needs MUJOCO_GL=egl (apt libegl1 libgl1); .ci/run sets it")
GRAY = np.full((336, 336, 3), 128, np.uint8)


def _prompt(contact, up, fwd, move, valid=(True, True, True, True)):
    return Prompt(contact_px=np.asarray(contact, np.float64), up_px=np.asarray(up, np.float64),
                  forward_px=np.asarray(fwd, np.float64), move_px=np.asarray(move, np.float64),
                  valid=np.asarray(valid))


def _angle(a, b):
    return extraction.angle_deg(np.asarray(a, np.float64), np.asarray(b, np.float64))


def test_hand_worked_prompt_of_test_draw():
    # test_draw's pose: contact (168.5, 168.5), red 13.85 px right, green 13.85 px down, yellow
    # 10 px left; the dot is hidden except its top pixel (165, 168).
    p = jnp.array([0.5 / F * 5.0, 0.5 / F * 5.0, 5.0])
    pose = Pose(contact=p, up=jnp.array([-1.0, 0, 0]), forward=jnp.array([0, -1.0, 0]),
                move_dir=jnp.array([-1.0, 0, 0]))
    pr = draw.prompt_from_pose(pose, Camera(K=geometry.intrinsics(), world_from_cam=jnp.eye(4)))
    img = draw.draw_prompt(GRAY, pr, "d")
    e, rep = extract.extract_prompt(img)
    assert rep.dot_pixels == 1 and rep.level == "d" and rep.contact_source == "dot+strokes"
    assert np.linalg.norm(np.asarray(e.contact_px) - [168.5, 168.5]) <= 0.5
    for name, true in (("up", [0, 1]), ("forward", [1, 0]), ("move", [0, -1])):
        assert _angle(getattr(e, f"{name}_px"), true) < 2.0, name
    # lengths: 13.85 px for red/green (fitted end within a pixel), 10 for yellow
    assert abs(rep.strokes["up"].length_px - 13.85) < 1.0
    assert abs(rep.strokes["move"].length_px - 10.0) < 1.0


def test_warm_kernels_compiles_what_a_read_uses():
    """After ``warm_kernels`` a level-(d) read adds no kernel specialisation: reader
    processes started after it load everything from numba's cache, none compiles. In a
    fresh interpreter, so that no earlier test's reads have compiled them already."""
    code = """
import numpy as np
from crayon_jax.prompts import draw, extract
from crayon_jax.types import Prompt
extract.warm_kernels()
kernels = (extract._classify_kernel, extract._screen_kernel)
before = [list(k.signatures) for k in kernels]
pr = Prompt(contact_px=np.array([120.3, 200.7]), up_px=np.array([-9.0, 8.0]),
            forward_px=np.array([7.0, 9.5]), move_px=np.array([-2.0, -9.8]),
            valid=np.array([True] * 4))
e, rep = extract.extract_prompt(draw.draw_prompt(np.full((336, 336, 3), 128, np.uint8), pr, "d"))
assert rep.level == "d" and isinstance(e.contact_px, np.ndarray), rep
assert all(before) and [list(k.signatures) for k in kernels] == before, before
"""
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=300)
    assert res.returncode == 0, res.stderr[-2000:]


@pytest.mark.parametrize("level", ["a", "b", "c", "d"])
def test_levels_found_exactly(level):
    pr = _prompt([120.3, 200.7], [-9.0, 8.0], [7.0, 9.5], [-2.0, -9.8])
    e, rep = extract.extract_prompt(draw.draw_prompt(GRAY, pr, level))
    n = "abcd".index(level)
    assert np.asarray(e.valid).tolist() == [True] + [j < n for j in range(3)]
    assert rep.level == level
    assert np.linalg.norm(np.asarray(e.contact_px) - [120.3, 200.7]) <= 0.71
    for j, name in enumerate(("up", "forward", "move")):
        if j < n:
            assert _angle(getattr(e, f"{name}_px"), getattr(pr, f"{name}_px")) < 3.0
        else:
            assert rep.strokes[name].reason == "absent"
            np.testing.assert_array_equal(np.asarray(getattr(e, f"{name}_px")), 0.0)


def test_fully_hidden_dot_from_strokes_common_start():
    # Found by random search: the three strokes cover every pixel of this dot.
    pr = _prompt([142.55783, 128.41934], [-0.47195, -8.38741], [-9.00681, 8.54695],
                 [9.08857, 4.17108])
    img = draw.draw_prompt(GRAY, pr, "d")
    assert not np.all(img == constants.COLORS["contact"], axis=-1).any()
    e, rep = extract.extract_prompt(img)
    assert rep.contact_source == "strokes" and rep.dot_pixels == 0
    assert np.linalg.norm(np.asarray(e.contact_px) - pr.contact_px) <= 1.0
    for name in ("up", "forward", "move"):
        assert _angle(getattr(e, f"{name}_px"), getattr(pr, f"{name}_px")) < 8.0


def test_stroke_hidden_under_yellow_is_reported_missing():
    # A drawer pull: red (-z) and yellow (+M) point the same way; red is 8 px, shorter than the
    # 10-px yellow, so yellow hides it completely: it must be missing, not guessed.
    pr = _prompt([150.5, 150.5], [0.0, 8.0], [9.0, 0.0], [0.0, 10.0])
    e, rep = extract.extract_prompt(draw.draw_prompt(GRAY, pr, "d"))
    assert not bool(e.valid[1]) and rep.strokes["up"].reason == "absent"
    assert bool(e.valid[2]) and bool(e.valid[3])
    assert rep.level == ""  # green and yellow without red is no protocol level
    np.testing.assert_array_equal(np.asarray(e.up_px), 0.0)


def test_unknown_colour_is_reported_not_used():
    pr = _prompt([100.5, 100.5], [-10.0, 3.0], [4.0, 10.0], [0.0, -10.0])
    img = draw.draw_prompt(GRAY, pr, "b")
    draw.draw_stroke(img, np.array([100.5, 100.5]), np.array([10.0, 6.0]), (255, 0, 255), 5)
    e, rep = extract.extract_prompt(img)
    assert np.asarray(e.valid).tolist() == [True, True, False, False]
    assert len(rep.unknown_colors) == 1
    rgb, n_px, _ = rep.unknown_colors[0]
    assert rgb == (255, 0, 255) and n_px > 20
    assert any("unknown" in s for s in rep.notes)


def test_colour_tolerance_and_beyond():
    pr = _prompt([200.5, 90.5], [-11.0, 4.0], [3.0, 12.0], [9.0, -4.0])
    img = draw.draw_prompt(GRAY, pr, "b").astype(np.int16)
    red = np.all(img == (255, 0, 0), axis=-1)
    shifted = img.copy()
    shifted[red] = (235, 20, 20)  # every channel 20 off: still red
    e, _ = extract.extract_prompt(shifted.astype(np.uint8))
    assert bool(e.valid[1]) and _angle(e.up_px, pr.up_px) < 3.0
    shifted[red] = (200, 60, 60)  # 55 off: not a crayon colour any more
    e, rep = extract.extract_prompt(shifted.astype(np.uint8))
    assert not bool(e.valid[1]) and rep.strokes["up"].reason == "absent"


def test_bad_inputs_name_the_problem():
    pr = _prompt([100.5, 100.5], [-10.0, 3.0], [4.0, 10.0], [0.0, -10.0])
    img = draw.draw_prompt(GRAY, pr, "d")
    brown = np.full((336, 336, 3), (130, 110, 90), np.uint8)
    with pytest.raises(extract.NoDotError, match="no blue contact dot"):
        extract.extract_prompt(brown)
    with pytest.raises(extract.NoDotError, match="no blue contact dot"):  # one stroke only
        extract.extract_prompt(draw.draw_prompt(
            brown, pr.replace(valid=np.array([False, True, False, False])), "d"))
    two = draw.draw_prompt(img, _prompt([250.5, 60.5], [0, 0], [0, 0], [0, 0]), "a")
    with pytest.raises(extract.MultipleDotsError, match="2 blue contact dots"):
        extract.extract_prompt(two)
    with pytest.raises(extract.ImageFormatError, match="grayscale"):
        extract.extract_prompt(img[..., 0])
    with pytest.raises(extract.ImageFormatError, match="grayscale image stored as RGB"):
        extract.extract_prompt(GRAY)
    with pytest.raises(extract.ImageFormatError, match="wrong image size 300x336"):
        extract.extract_prompt(img[:300])
    with pytest.raises(extract.ImageFormatError, match="uint8"):
        extract.extract_prompt(img.astype(np.float32) / 255)
    with pytest.raises(extract.ImageFormatError, match="RGBA"):
        extract.extract_prompt(np.concatenate([img, img[..., :1]], -1))
    # any size is accepted when asked
    e, _ = extract.extract_prompt(img[:300], extract.ExtractConfig(image_size=None))
    assert np.linalg.norm(np.asarray(e.contact_px) - [100.5, 100.5]) <= 0.71


def test_tiny_blue_speck_is_not_a_second_dot():
    pr = _prompt([100.5, 100.5], [-10.0, 3.0], [4.0, 10.0], [0.0, -10.0])
    img = draw.draw_prompt(GRAY, pr, "d")
    img[300, 300] = (0, 0, 255)
    e, rep = extract.extract_prompt(img)
    assert rep.ignored_specks == ((300.5, 300.5),)
    assert np.linalg.norm(np.asarray(e.contact_px) - [100.5, 100.5]) <= 1.0


# --- round trips on renders of shared objects (CI subset) -----------------------------------

CI_RENDER_IDS = ("40147", "7221", "100189")


@pytest.fixture(scope="module")
def ci_views(ci_converted):
    root, _ = ci_converted
    return extraction.render_views(root, CI_RENDER_IDS, views_per_object=2, seed=3)


def _check_bounds(records, contact_max):
    summ = extraction.summarize(records)
    for level in "abcd":
        s = summ[level]
        assert s["raised"] == 0, level
        assert s["contact_p95"] <= 1.0 and s["contact_max"] <= contact_max, (level, s)
        assert s["strokes_false_positive"] == 0, (level, s)
        if level != "a":
            assert s["dir_p50"] <= 3.0 and s["dir_p95"] <= 8.0, (level, s)
            assert s["strokes_found"] >= 0.9 * s["strokes_drawn"], (level, s)
    return summ


@needs_gl
def test_round_trip_on_renders_protocol_strokes(ci_views):
    recs = extraction.round_trip(ci_views, n_prompts=36, seed=11)
    assert len({r["prompt"] for r in recs}) == 36
    # The protocol dot is centred on the contact's pixel: the contact is found in it.
    _check_bounds(recs, contact_max=0.75)


@needs_gl
def test_round_trip_on_renders_hand_drawn_strokes(ci_views):
    # width 3.5-7 px, colours +-20 per channel, strokes starting 0-4 px from the contact
    recs = extraction.round_trip(ci_views, n_prompts=36, seed=12, hand=True)
    _check_bounds(recs, contact_max=1.5)


@pytest.mark.parametrize("deg", [0.0, 33.0, 90.0, 211.5])
def test_pruned_full_circle_screen_keeps_every_candidate(deg):
    """The full-circle scan screened through ``_screen_pruned`` gives the same result as the
    full screen: every (width, direction) it prunes (+inf) was screened more than twice the
    screen's error above the least, and those it keeps have the full screen's values."""
    contact = np.array([168.0, 160.0])
    d = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg))])
    img = draw.draw_prompt(GRAY, _prompt(contact, 34 * d, np.zeros(2), np.zeros(2),
                                         (True, True, False, False)), "b")
    cls = extract.classify_pixels(img)
    vis = np.argwhere(cls == 1)
    bg = extract._forbidden_near(cls, vis, 1, True) + 0.5
    vis = vis + 0.5
    theta = np.broadcast_to(np.deg2rad(np.arange(0.0, 360.0, 1.0)), (2, 360))
    cs = np.stack([contact + 0.5, contact + [0.5, 1.5]])
    half, prior, k = np.array([2.5]), np.zeros(1), 1.0 / extract.ExtractConfig().soft_px
    full = extract._screen(theta, cs, vis, bg, half, prior, k)
    pruned = extract._screen_pruned(theta, cs, vis, bg, half, prior, k)
    err = extract._screen_err(vis, bg)
    least = full.min((1, 2))
    gone = np.isinf(pruned)
    assert 0.5 < gone.mean() < 1.0  # most directions pruned, the stroke's kept
    assert (full[gone] > np.broadcast_to(least[:, None, None], full.shape)[gone] + 2 * err).all()
    np.testing.assert_allclose(pruned[~gone], full[~gone], rtol=0, atol=1e-9)
    picks = {}
    for prune in (False, True):
        where = extract._screened_argmin(theta, cs, vis, bg, [5.0], prior, k, prune)[3]
        picks[prune] = [where(c)[1] for c in range(2)]
    assert picks[True] == picks[False]
    assert abs((picks[True][0] - deg + 180) % 360 - 180) <= 1  # the drawn stroke's direction


@pytest.mark.parametrize("widths", [(5.0,), (3.0, 5.0, 8.0)])
def test_screen_is_within_its_error_bound_of_the_exact_loss(widths):
    """``_screen`` (the fused float32 kernel, saturated sigmoids taken as 0 or 1) against the
    float64 ``_stroke_loss`` plus prior at every (contact, width, direction) of a drawn stroke,
    its background beside it and pixels far from it: within ``_screen_err``, and not equal (it
    is a screen)."""
    contact = np.array([168.0, 160.0])
    d = np.array([np.cos(np.radians(57.0)), np.sin(np.radians(57.0))])
    img = draw.draw_prompt(GRAY, _prompt(contact, 30 * d, np.zeros(2), np.zeros(2),
                                         (True, True, False, False)), "b")
    cls = extract.classify_pixels(img)
    vis = np.argwhere(cls == 1)
    far = np.array([[20.5, 20.5], [300.5, 40.5]])  # background far from every strip
    bg = np.concatenate([extract._forbidden_near(cls, vis, 1, True) + 0.5, far])
    vis = vis + 0.5
    theta = np.deg2rad(np.stack([np.arange(0.0, 360.0, 3.0), np.arange(50.0, 62.0, 0.1)]))
    cs = np.stack([contact + 0.5, contact + [0.3, 0.7]])
    half = np.asarray(widths) / 2.0
    prior = np.abs(np.asarray(widths) - 5.0)
    k = 1.0 / extract.ExtractConfig().soft_px
    screened = extract._screen(theta, cs, vis, bg, half, prior, k)  # [C, W, T]
    exact = np.empty_like(screened)
    for c in range(len(cs)):
        a_v, x_v = extract._stroke_frames(theta[c:c + 1], cs[c:c + 1], vis)
        a_b, x_b = extract._stroke_frames(theta[c:c + 1], cs[c:c + 1], bg)
        for w in range(len(half)):
            loss, _, _ = extract._stroke_loss(a_v[0], x_v[0], a_b[0], x_b[0],
                                              np.full(theta.shape[1], half[w]), k)
            exact[c, w] = loss + prior[w]
    dev = np.abs(screened - exact)
    assert dev.max() <= extract._screen_err(vis, bg) / 5  # < 1e-6 a pixel, as claimed
    assert dev.max() > 0


EXP_SCREEN_ERR = 2.2e-7  # _exp_screen's relative error bound (its docstring)


@numba.njit
def _exp_screen_all(x):
    """``_exp_screen`` of each of ``x [N]`` float32 (as the kernel calls it: compiled)."""
    out = np.empty_like(x)
    for i in range(len(x)):
        out[i] = extract._exp_screen(x[i])
    return out


def test_exp_screen_within_its_bound_on_a_dense_grid():
    """``_exp_screen`` against float64 ``exp`` on 2^23 + 1 float32 points spread over
    ``[-_SATURATE, _SATURATE]`` (~22000 in each reduction interval), and on the 16 float32
    neighbours each side of every interval's ends ``(n + 1/2) ln2 / 8``, where ``|r|`` is largest
    and ``rint`` may round either way: within its bound, and not exact (it is not libm's)."""
    s = extract._SATURATE
    grid = np.linspace(-s, s, 2 ** 23 + 1).astype(np.float32)
    ends = ((np.arange(-extract._EXP_N, extract._EXP_N) + 0.5) * np.log(2.0) / 8.0)
    ends = ends[np.abs(ends) <= s].astype(np.float32)
    near = [ends]
    for step in (np.float32(np.inf), np.float32(-np.inf)):
        x = ends
        for _ in range(16):
            x = np.nextafter(x, step)
            near.append(x)
    for x in (grid, np.concatenate(near)):
        rel = np.abs(_exp_screen_all(x) / np.exp(x.astype(np.float64)) - 1.0)
        assert rel.max() <= EXP_SCREEN_ERR, (rel.max(), x[rel.argmax()])
        assert rel.max() > 2.0 ** -24


def test_exp_screen_hand_worked():
    """exp(0) = 1 exactly (n = 0, r = 0, p = 1, table entry 2^0); within the bound:
    exp(ln 2) = 2 (n = 8: the table's exact 2, r = 1.9e-9, the float32 ln 2's excess),
    exp(1) = e, and the range ends exp(+-16.5) (n = +-190, r = +-0.0378)."""
    f = extract._exp_screen
    assert f(np.float32(0.0)) == 1.0
    assert abs(f(np.float32(math.log(2.0))) - 2.0) <= 2.0 * EXP_SCREEN_ERR
    assert abs(f(np.float32(1.0)) - math.e) <= math.e * EXP_SCREEN_ERR
    for x in (16.5, -16.5):
        assert abs(f(np.float32(x)) / math.exp(x) - 1.0) <= EXP_SCREEN_ERR, x


def test_screen_kernel_fuses_only_exp_screen():
    """FMA (``_exp_screen``'s ``contract``) only in float32 instructions of ``_screen_kernel``'s
    machine code: its float64 frame coordinates keep ``_stroke_frames``' roundings (the same
    strips). The kernel is compiled again, uncached, to be inspected."""
    k = extract._screen_kernel
    kernel = numba.njit(**{o: v for o, v in k.targetoptions.items() if o != "nopython"})(
        k.py_func)
    theta, d = np.zeros((1, 3)), np.ones((1, 4))
    kernel(np.cos(theta), np.sin(theta), d, d, d, d, np.array([2.5]), 4.0, np.empty((1, 1, 3)))
    asm = kernel.inspect_asm(kernel.signatures[0])
    fused = re.findall(r"\bvfn?m(?:add|sub)\w*[sp]([sd])\b", asm)  # scalar or packed
    assert "d" not in fused
    if llvm.get_host_cpu_features().get("fma", False):
        assert "s" in fused  # (the host has FMA: _exp_screen's are there)


@pytest.mark.parametrize("tol", [0, 24, 55, 80])
def test_classify_pixels_is_the_plain_rule(tol):
    """The kernel (which skips the palette for low-spread pixels) against the rule written
    out in numpy: random colours, and colours at every spread near the skip bound
    (``spread(green) - 2 tol``) and at palette colours +- tol."""
    rng = np.random.default_rng(tol)
    pal = np.array([constants.COLORS[e] for e in extract.ELEMENTS], np.int64)
    near = np.concatenate([np.clip(pal[i] + rng.integers(-tol - 2, tol + 3, (500, 3)), 0, 255)
                           for i in range(4)])
    bound = 128 - 2 * tol
    grey = rng.integers(0, 100, (2000, 1)) + np.zeros((1, 3), np.int64)
    grey[:, 1] += np.clip(rng.integers(bound - 3, bound + 4, 2000), 0, 155)
    px = np.concatenate([rng.integers(0, 256, (20000, 3)), near, grey]).astype(np.uint8)
    d = np.abs(px[:, None, :].astype(np.int64) - pal[None]).max(-1)  # [N, 4]
    spread = px.max(-1).astype(np.int64) - px.min(-1)
    want = np.where(d.min(-1) <= tol, d.argmin(-1),
                    np.where(spread >= 150, extract.UNKNOWN, extract.BACKGROUND))
    np.testing.assert_array_equal(extract.classify_pixels(px[None], tol)[0], want)


def test_classify_pixels_hand_worked():
    """Nearest crayon colour by Chebyshev distance within the tolerance (24), else unknown
    from a channel spread (max - min) of 150, else background."""
    blue, red = constants.COLORS["contact"], constants.COLORS["up"]
    px = [blue, np.add(blue, (24, -24, 0)), np.add(blue, (25, 0, 0)), red, (250, 0, 250),
          (128, 128, 128), (200, 60, 100), (150, 0, 0), (149, 0, 0), (20, 148, 20)]
    img = np.clip(np.array(px, np.int64), 0, 255).astype(np.uint8)[None]
    bg, unknown = extract.BACKGROUND, extract.UNKNOWN
    want = [0, 0, unknown, 1, unknown, bg, bg, unknown, bg, 2]
    np.testing.assert_array_equal(extract.classify_pixels(img)[0], want)
