"""Lift: projected pose -> 3D contact and rotation from observed depth only."""

import jax.numpy as jnp
import numpy as np

from crayon_jax import geometry
from crayon_jax.prompts import draw, extract, lift


def _plane_view(normal_w, point_w, cam):
    """Analytic depth map of the plane through ``point_w`` with normal ``normal_w``."""
    K = np.asarray(cam.K)
    R = np.asarray(cam.world_from_cam)[:3, :3]
    t = np.asarray(cam.world_from_cam)[:3, 3]
    n_c, p_c = R.T @ normal_w, R.T @ (point_w - t)
    rr, cc = np.mgrid[:336, :336] + 0.5
    rays = np.stack([(cc - K[0, 2]) / K[0, 0], (rr - K[1, 2]) / K[1, 1], np.ones_like(rr)], -1)
    # ray * z lies on the plane: n . (ray z - p) = 0
    return (n_c @ p_c) / (rays @ n_c)


def _setup(seed):
    rng = np.random.default_rng(seed)
    cam = geometry.make_camera(jnp.array(5.0), jnp.array(rng.uniform(-0.7, 0.7)),
                               jnp.array(rng.uniform(0.5, 1.0)))
    eye = np.asarray(cam.world_from_cam)[:3, 3]
    P = rng.uniform(-0.3, 0.3, 3)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    if n @ (eye - P) < 0.3 * np.linalg.norm(eye - P):  # face the camera, not grazing
        n = (eye - P) / np.linalg.norm(eye - P) + 0.5 * n
        n /= np.linalg.norm(n)
    z = -n + rng.uniform(-0.05, 0.05, 3)
    z /= np.linalg.norm(z)
    y = rng.normal(size=3)
    y -= (y @ z) * z
    y /= np.linalg.norm(y)
    m = rng.normal(size=3)
    m /= np.linalg.norm(m)
    from crayon_jax.types import Pose

    pose = Pose(contact=jnp.asarray(P), up=jnp.asarray(z), forward=jnp.asarray(y),
                move_dir=jnp.asarray(m))
    return cam, pose, _plane_view(n, P, cam)


def _rot_err_deg(a, b):
    c = (np.trace(np.asarray(a).T @ np.asarray(b)) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1, 1))))


def test_projected_pose_lifts_back():
    for seed in range(20):
        cam, pose, depth = _setup(seed)
        pr = draw.prompt_from_pose(pose, cam)
        # nearest pixel: the point moves only along its ray, by the depth change across the
        # pixel (the depth map's resolution at this pixel)
        got, valid, info = lift.pose_from_prompt(pr, depth, cam)
        assert valid.all()
        r, c = np.floor(np.asarray(pr.contact_px)).astype(int)
        _, z_true = geometry.project(pose.contact, cam)
        pix = depth[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2]
        res = (pix.max() - pix.min()) / 2
        ray_len = np.linalg.norm(info["point_cam"]) / info["point_cam"][2]
        assert np.linalg.norm(got.contact - np.asarray(pose.contact)) <= res * ray_len + 1e-4
        # plane mode interpolates inverse depth: exact on planes
        got_p, _, _ = lift.pose_from_prompt(pr, depth, cam, depth_mode="plane")
        np.testing.assert_allclose(got_p.contact, pose.contact, atol=2e-4)
        assert abs(info["depth"] - float(z_true)) <= res + 1e-6
        # the red and green strokes are inverted exactly: the rotation comes back within 1 deg
        rot_true, _ = geometry.gripper_rotation(pose.up, pose.forward)
        rot_got, _ = geometry.gripper_rotation(jnp.asarray(got_p.up), jnp.asarray(got_p.forward))
        assert _rot_err_deg(rot_true, rot_got) < 1.0, seed


def test_predicted_camera_directions_to_rotation_and_observed_sign_rule():
    for seed in range(10):
        cam, pose, depth = _setup(seed)
        z_cam = np.asarray(geometry.dirs_world_to_cam(pose.up, cam))
        y_cam = np.asarray(geometry.dirs_world_to_cam(pose.forward, cam))
        rot_true, _ = geometry.gripper_rotation(pose.up, pose.forward)
        # a non-orthogonal, unnormalised prediction is re-orthonormalised
        rot, ok, flipped = lift.rotation_from_directions(2.0 * z_cam, y_cam + 0.01 * z_cam, cam)
        assert bool(ok) and not bool(flipped) and _rot_err_deg(rot, rot_true) < 1.0
        # observed normal from the depth map flips a z predicted out of the surface
        pr = draw.prompt_from_pose(pose, cam)
        r, c = np.floor(np.asarray(pr.contact_px)).astype(int)
        n_obs = np.asarray(lift.depth_normals(jnp.asarray(depth, jnp.float32), cam.K))[r, c]
        rot2, ok2, flipped2 = lift.rotation_from_directions(-z_cam, y_cam, cam, n_obs)
        assert bool(flipped2)
        assert _rot_err_deg(rot2, rot_true) < 1.0 or np.allclose(
            np.asarray(rot2)[:, 2], np.asarray(pose.up), atol=0.02)
        rot3, _, flipped3 = lift.rotation_from_directions(z_cam, y_cam, cam, n_obs)
        assert not bool(flipped3) and _rot_err_deg(rot3, rot_true) < 1.0


def test_lift_stroke_inverts_stroke_vector_and_bad_depth():
    cam, pose, depth = _setup(3)
    pc = geometry.world_to_cam(pose.contact, cam)
    v = geometry.dirs_world_to_cam(pose.up, cam)
    off = geometry.stroke_vector(pc, v, cam.K, 0.13)
    cands, exact = lift.lift_stroke(pc, off, cam.K)
    assert bool(exact.all())
    assert min(float(jnp.linalg.norm(c - v)) for c in cands) < 1e-3
    # background (inf) or outside the image is invalid, not a silent (0, 0, 0)
    assert lift.depth_at(np.full((336, 336), np.inf), (10.5, 10.5)) == (np.inf, False)
    assert not lift.depth_at(depth, (400.0, 10.0))[1]


def test_extracted_prompt_lifts_to_the_contact():
    cam, pose, depth = _setup(7)
    pr = draw.prompt_from_pose(pose, cam)
    img = np.full((336, 336, 3), (120, 100, 90), np.uint8)
    e, _ = extract.extract_prompt(draw.draw_prompt(img, pr, "c"))
    got, valid, _ = lift.pose_from_prompt(e, depth, cam, depth_mode="plane")
    assert valid.tolist() == [True, True, True, False]
    # < 1 px contact error at ~5 m is < 1 cm on the surface (grazing planes stretch it)
    assert np.linalg.norm(got.contact - np.asarray(pose.contact)) < 0.03
    assert float(np.dot(got.up, np.asarray(pose.up))) > 0.8


def test_lift_stroke_is_accurate_in_float32():
    """The stroke inversion without the ~|P|^2 cancellation: over 500 random contacts 1-2.5 m
    away, the lifted direction is within 5e-4 of the drawn one (the b^2 - |P|^2 + L^2 form
    reached 7.5e-3 in float32 on these draws)."""
    rng = np.random.default_rng(1)
    K = jnp.array([[400.0, 0, 168], [0, 400.0, 168], [0, 0, 1]])
    p = np.stack([rng.uniform(-0.3, 0.3, 500), rng.uniform(-0.3, 0.3, 500),
                  rng.uniform(1.0, 2.5, 500)], -1)
    v = rng.normal(size=(500, 3))
    v /= np.linalg.norm(v, axis=-1, keepdims=True)
    p32, v32 = jnp.asarray(p, jnp.float32), jnp.asarray(v, jnp.float32)
    cands, _ = lift.lift_stroke(p32, geometry.stroke_vector(p32, v32, K, 0.13), K)
    err = np.min(np.linalg.norm(np.asarray(cands) - v[:, None], axis=-1), -1)
    assert err.max() < 5e-4, err.max()


def test_normal_at_is_depth_normals_at_the_pixel():
    """One pixel's normal from its 3 x 3 neighbourhood equals the whole map's, inside and on
    the image border (one-sided differences), on a rough depth map with a far patch."""
    rng = np.random.default_rng(0)
    d = (1.0 + 0.3 * rng.random((336, 336))).astype(np.float32)
    d[100:150, 100:150] = 2e3
    K = np.array([[400.0, 0, 168], [0, 400.0, 168], [0, 0, 1]])
    full = np.asarray(lift.depth_normals(jnp.asarray(d), jnp.asarray(K)))
    pix = [(0, 0), (335, 335), (0, 200), (200, 335), (99, 99), (100, 100), (149, 150)]
    pix += [tuple(rng.integers(0, 336, 2)) for _ in range(100)]
    for r, c in pix:
        np.testing.assert_allclose(lift.normal_at(d, (r + 0.3, c + 0.7), K), full[r, c],
                                   atol=1e-4, err_msg=str((r, c)))


def test_lift_prompts_is_pose_from_prompt_row_by_row_and_the_move_prior():
    """The batched lift gives each row's ``pose_from_prompt``; with a task sign, a prompt
    without a yellow stroke gets M = -sign * z, and one with it an M that still draws it."""
    import jax

    rows, depths, cams = [], [], []
    for seed in range(6):
        cam, pose, depth = _setup(seed)
        pr = draw.prompt_from_pose(pose, cam)
        if seed % 2:
            pr = pr.replace(valid=np.array([True, True, True, False]))
        rows.append((pr, depth, cam))
        depths.append(depth)
        cams.append(cam)
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: np.stack([np.asarray(x) for x in a]),
                                              *xs)
    prs, cam_b = stack([r[0] for r in rows]), stack(cams)
    pose_b, valid_b, _ = lift.lift_prompts(prs, np.stack(depths), cam_b)
    for i, (pr, depth, cam) in enumerate(rows):
        one, valid, _ = lift.pose_from_prompt(pr, depth, cam)
        assert valid.tolist() == valid_b[i].tolist()
        for f in ("contact", "up", "forward", "move_dir"):
            np.testing.assert_allclose(getattr(pose_b, f)[i], getattr(one, f), atol=1e-5)
        if i % 2:
            assert np.all(one.move_dir == 0)  # no stroke, no prior: zero M
    sign = np.array([1.0, -1.0, 1.0, -1.0, -1.0, 1.0])
    pose_s, _, info = lift.lift_prompts(prs, np.stack(depths), cam_b, task_sign=sign)
    for i in range(6):
        if i % 2:
            np.testing.assert_allclose(pose_s.move_dir[i], -sign[i] * pose_s.up[i], atol=1e-6)
        else:  # M in the yellow stroke's plane: it projects to the drawn stroke's direction
            cam = cams[i]
            m_cam = np.asarray(geometry.dirs_world_to_cam(jnp.asarray(pose_s.move_dir[i]), cam))
            off = np.asarray(geometry.stroke_vector(jnp.asarray(info["point_cam"][i]),
                                                    jnp.asarray(m_cam), cam.K, 0.05))
            drawn = np.asarray(rows[i][0].move_px)
            cos = off @ drawn / (np.linalg.norm(off) * np.linalg.norm(drawn))
            assert cos > 0.999, (i, cos)
