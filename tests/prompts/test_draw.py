"""Golden tests of crayon drawing (PROTOCOL.md §6) on a hand-worked camera and pose."""

import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax import constants, geometry
from crayon_jax.prompts import draw
from crayon_jax.types import Camera, Pose, Prompt

F = constants.FOCAL_PX  # 532.8 px
DEPTH = 5.0


def _camera():
    # Camera at the world origin, axes equal to the world's: camera frame == world frame.
    return Camera(K=geometry.intrinsics(), world_from_cam=jnp.eye(4))


def _pose():
    # P projects to continuous (168.5, 168.5): the centre of pixel (168, 168).
    p = jnp.array([0.5 / F * DEPTH, 0.5 / F * DEPTH, DEPTH])
    return Pose(contact=p,
                up=jnp.array([-1.0, 0.0, 0.0]),  # red stroke toward -z = +x: to the right
                forward=jnp.array([0.0, -1.0, 0.0]),  # green toward -y = +y: downward
                move_dir=jnp.array([-1.0, 0.0, 0.0]))  # yellow toward +M = -x: to the left


def _is(img, rgb):
    return np.all(img == np.array(rgb, np.uint8), axis=-1)


def test_prompt_numbers_hand_worked():
    pr = draw.prompt_from_pose(_pose(), _camera())
    # 0.13 m at 5 m depth spans f * 0.13 / 5 = 13.853 px.
    L = F * 0.13 / DEPTH
    np.testing.assert_allclose(pr.contact_px, [168.5, 168.5], atol=1e-4)
    np.testing.assert_allclose(pr.up_px, [0.0, L], atol=1e-3)
    np.testing.assert_allclose(pr.forward_px, [L, 0.0], atol=1e-3)
    np.testing.assert_allclose(pr.move_px, [0.0, -10.0], atol=1e-4)
    assert np.asarray(pr.valid).all()


def test_golden_pixels_level_d():
    pr = draw.prompt_from_pose(_pose(), _camera())
    img = draw.draw_prompt(np.full((336, 336, 3), 200, np.uint8), pr, "d")
    red, green = _is(img, (255, 0, 0)), _is(img, (0, 128, 0))
    blue, yellow = _is(img, (0, 0, 255)), _is(img, (255, 255, 0))
    # Only the four exact colours and the background exist: no antialiasing.
    assert (red | green | blue | yellow | _is(img, (200, 200, 200))).all()
    # Red: row band 166..170 (168.5 +- 2.5), columns up to 182.35 -> last column 181.
    assert red[166:171, 172:182].all()
    assert not red[:, 182:].any() and not red[165].any() and not red[171].any()
    # Red starts at col 168 (centre 168.5 = the contact); yellow (drawn later) covers col 168,
    # green covers rows 168..170 x cols 166..170: 2 rows x 13 + 3 rows x 11 stay red.
    assert red.sum() == 2 * 13 + 3 * 11
    # Green: column band 166..170, rows down to 182.35 -> last row 181.
    assert green[171:182, 166:171].all()  # rows 168..170 x cols 166..168 are under yellow
    assert not green[182:].any() and not green[:, 165].any() and not green[:, 171].any()
    # Yellow: 10 px to the left, centre 168.5 to 158.5 (both ends included): columns 158..168.
    assert yellow[166:171, 158:166].all() and yellow.sum() == 5 * 11
    assert not yellow[:, :158].any() and not yellow[:, 170:].any()
    # Blue disk (r = 3, 29 px) drawn first: only its top pixel stays visible.
    assert np.argwhere(blue).tolist() == [[165, 168]]


def test_levels_and_disk():
    pr = draw.prompt_from_pose(_pose(), _camera())
    bg = np.zeros((336, 336, 3), np.uint8)
    a = draw.draw_prompt(bg, pr, "a")
    blue = _is(a, (0, 0, 255))
    rr, cc = np.mgrid[:336, :336]
    disk = (rr - 168) ** 2 + (cc - 168) ** 2 <= 9
    np.testing.assert_array_equal(blue, disk)
    assert blue.sum() == 29
    b = draw.draw_prompt(bg, pr, "b")
    assert _is(b, (255, 0, 0)).any() and not _is(b, (0, 128, 0)).any()
    c = draw.draw_prompt(bg, pr, "c")
    assert _is(c, (0, 128, 0)).any() and not _is(c, (255, 255, 0)).any()
    assert (bg == 0).all()  # input untouched


def test_diagonal_stroke_length():
    # A 45 degree stroke: the drawn red pixels' extent along the stroke equals its length.
    pose = _pose().replace(up=-geometry.normalize(jnp.array([1.0, 1.0, 0.0])))
    pr = draw.prompt_from_pose(pose, _camera())
    img = draw.draw_prompt(np.zeros((336, 336, 3), np.uint8), pr, "b")
    pts = np.argwhere(_is(img, (255, 0, 0))) + 0.5 - np.asarray(pr.contact_px)
    u = np.asarray(pr.up_px) / np.linalg.norm(pr.up_px)
    along = pts @ u
    across = pts @ np.array([-u[1], u[0]])
    assert along.max() == pytest.approx(np.linalg.norm(pr.up_px), abs=0.75)
    assert np.abs(across).max() <= 2.5 + 0.75


def test_invalid_elements_and_bad_input():
    pr = draw.prompt_from_pose(_pose(), _camera())
    pr = pr.replace(valid=jnp.array([True, False, True, True]))
    img = draw.draw_prompt(np.zeros((336, 336, 3), np.uint8), pr, "d")
    assert not _is(img, (255, 0, 0)).any() and _is(img, (0, 128, 0)).any()
    with pytest.raises(ValueError, match="level"):
        draw.draw_prompt(img, pr, "e")
    with pytest.raises(ValueError, match="uint8"):
        draw.draw_prompt(img.astype(np.float32), pr, "d")
    behind = _pose().replace(contact=jnp.array([0.0, 0.0, -5.0]))
    assert not np.asarray(draw.prompt_from_pose(behind, _camera()).valid).any()


def test_same_projection_as_geometry():
    # The stroke vector is the difference of two geometry.project results (world points).
    cam = geometry.make_camera(5.0, 0.3, 0.6)
    pose = Pose(contact=jnp.array([0.1, -0.2, 0.3]), up=geometry.normalize(jnp.array([1., 2, 3])),
                forward=geometry.normalize(jnp.array([3., -1, -1.0 / 3])),
                move_dir=jnp.array([0.0, 0.0, 1.0]))
    pr = draw.prompt_from_pose(pose, cam)
    end, _ = geometry.project(pose.contact - 0.13 * pose.up, cam)
    start, _ = geometry.project(pose.contact, cam)
    np.testing.assert_allclose(pr.up_px, end - start, atol=1e-4)
    assert isinstance(pr, Prompt)
