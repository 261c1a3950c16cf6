"""Camera and gripper-rotation math against hand-worked values and MuJoCo's renderer."""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crayon_jax import geometry
from crayon_jax.types import Camera, tree_index


def _identity_camera():
    return Camera(K=geometry.intrinsics(), world_from_cam=jnp.eye(4))


def test_intrinsics_hand_worked():
    # f = 168 / tan(17.5 deg) = 168 / 0.315299 = 532.83 px; principal point (168, 168).
    K = np.asarray(geometry.intrinsics())
    np.testing.assert_allclose(K[0, 0], 532.8281, atol=1e-3)
    np.testing.assert_allclose(K[1, 1], K[0, 0])
    np.testing.assert_allclose(K[:2, 2], [168.0, 168.0])


def test_project_hand_worked():
    cam = _identity_camera()
    # On the optical axis: the image centre, depth 2.
    rc, z = geometry.project(jnp.array([0.0, 0.0, 2.0]), cam)
    np.testing.assert_allclose(rc, [168.0, 168.0], atol=1e-4)
    np.testing.assert_allclose(z, 2.0)
    # (0.1, 0.2, 2): col = 532.83 * 0.05 + 168 = 194.64; row = 532.83 * 0.1 + 168 = 221.28.
    rc, _ = geometry.project(jnp.array([0.1, 0.2, 2.0]), cam)
    np.testing.assert_allclose(rc, [221.283, 194.641], atol=1e-2)


def test_look_at_axes():
    # From (-5, 0, 0) looking at the origin: forward +x, right = forward x up = -y, down = -z.
    pose = np.asarray(geometry.look_at(jnp.array([-5.0, 0, 0]), jnp.zeros(3)))
    np.testing.assert_allclose(pose[:3, 2], [1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(pose[:3, 0], [0, -1, 0], atol=1e-6)
    np.testing.assert_allclose(pose[:3, 1], [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(pose[:3, 3], [-5, 0, 0])


def test_spherical_eye_front_is_minus_x():
    eye = np.asarray(geometry.spherical_eye(jnp.array(5.0), jnp.array(0.0), jnp.array(0.0)))
    np.testing.assert_allclose(eye, [-5, 0, 0], atol=1e-6)
    eye = np.asarray(geometry.spherical_eye(jnp.array(2.0), jnp.array(0.0), jnp.pi / 2))
    np.testing.assert_allclose(eye, [0, 0, 2], atol=1e-6)


def test_project_unproject_roundtrip_batched():
    key = jax.random.PRNGKey(0)
    cams = jax.vmap(lambda k: geometry.sample_camera(k, 1.0))(jax.random.split(key, 16))
    pts = jax.random.uniform(key, (16, 3), minval=-0.5, maxval=0.5)
    rc, depth = geometry.project(pts, cams)
    back = geometry.unproject(rc, depth, cams)
    np.testing.assert_allclose(back, pts, atol=1e-4)
    # batched == stacked singles
    single = jnp.stack([geometry.project(pts[i], tree_index(cams, i))[0] for i in range(16)])
    np.testing.assert_allclose(rc, single, atol=1e-4)


def test_sample_camera_ranges():
    cams = jax.vmap(lambda k: geometry.sample_camera(k, 0.8))(
        jax.random.split(jax.random.PRNGKey(3), 256))
    eye = np.asarray(cams.world_from_cam[:, :3, 3])
    dist = np.linalg.norm(eye, axis=1)
    assert dist.min() >= 4.5 * 0.8 - 1e-4 and dist.max() <= 5.5 * 0.8 + 1e-4
    elev = np.degrees(np.arcsin(eye[:, 2] / dist))
    assert elev.min() >= 30 - 1e-3 and elev.max() <= 60 + 1e-3
    azim = np.degrees(np.arctan2(eye[:, 1], -eye[:, 0]))  # relative to the -x front
    assert np.abs(azim).max() <= 45 + 1e-3


def test_gripper_rotation_orthonormal_and_degenerate():
    z = jnp.array([[0.0, 0.0, 2.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0], [jnp.nan, 0, 1]])
    y = jnp.array([[0.3, 1.0, 0.5], [0.0, 0.0, 1.0], [0.0, 0.0, 3.0], [0.0, 1.0, 0.0]])
    rot, ok = geometry.gripper_rotation(z, y)
    np.testing.assert_array_equal(ok, [True, True, False, False])
    for i in range(2):
        r = np.asarray(rot[i])
        np.testing.assert_allclose(r.T @ r, np.eye(3), atol=1e-6)
        np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-6)
        np.testing.assert_allclose(r[:, 2], np.asarray(z[i]) / np.linalg.norm(z[i]), atol=1e-6)
    # y = (0.3, 1, 0.5) minus its z part -> (0.3, 1, 0) / |.|
    np.testing.assert_allclose(rot[0][:, 1], np.array([0.3, 1.0, 0.0]) / np.hypot(0.3, 1.0),
                               atol=1e-6)


def test_cam_to_mujoco_quat_roundtrip():
    pose = geometry.look_at(jnp.array([-4.0, 1.0, 3.0]), jnp.zeros(3))
    q = np.asarray(geometry.cam_to_mujoco_quat(pose))
    import mujoco

    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q)
    np.testing.assert_allclose(mat.reshape(3, 3), np.asarray(pose[:3, :3]) * [1, -1, -1],
                               atol=1e-6)


@pytest.mark.skipif(os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"),
                    reason="needs MUJOCO_GL=egl (apt libegl1 libgl1); .ci/run sets it")
def test_projection_matches_mujoco_renderer():
    import mujoco

    # An emissive sphere renders uniformly red, so its pixel centroid is its projected centre.
    xml = """<mujoco><visual><global offwidth="336" offheight="336"/></visual>
      <asset><material name="glow" rgba="1 0 0 1" emission="1" specular="0"/></asset><worldbody>
      <light pos="0 0 5" dir="0 0 -1"/>
      <geom name="s" pos="0.12 -0.08 0.1" size="0.02" material="glow" contype="0"
            conaffinity="0"/>
      <camera name="c" pos="0 0 0" fovy="35"/></worldbody></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    pose = geometry.look_at(jnp.array([-1.2, 0.5, 0.9]), jnp.zeros(3))
    m.cam_pos[0] = np.asarray(pose[:3, 3])
    m.cam_quat[0] = np.asarray(geometry.cam_to_mujoco_quat(pose))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    with mujoco.Renderer(m, 336, 336) as r:
        r.update_scene(d, camera="c")
        img = r.render()
    red = (img[..., 0] > 150) & (img[..., 1] < 80) & (img[..., 2] < 80)
    assert red.sum() > 20
    rows, cols = np.nonzero(red)
    centroid = np.array([rows.mean() + 0.5, cols.mean() + 0.5])
    cam = Camera(K=geometry.intrinsics(), world_from_cam=pose)
    rc, _ = geometry.project(jnp.array([0.12, -0.08, 0.1]), cam)
    # a sphere's image centroid is within a fraction of a pixel of its projected centre
    np.testing.assert_allclose(centroid, np.asarray(rc), atol=0.75)


# --- the dtype-generic one copy (host numpy float64 and jnp float32, jitted) -----------------

_K = np.array([[100.0, 0.0, 50.0], [0.0, 200.0, 40.0], [0.0, 0.0, 1.0]])
_BACKENDS = [
    pytest.param(lambda *a: a, np.float64, id="numpy-float64"),
    pytest.param(lambda *a: tuple(jnp.asarray(x, jnp.float32) for x in a), np.float32,
                 id="jnp-float32"),
]


@pytest.mark.parametrize("cast, dtype", _BACKENDS)
def test_pixel_to_cam_hand_worked(cast, dtype):
    # x = (250 - 50) / 100 * 2 = 4; y = (140 - 40) / 200 * 2 = 1; z = 2.
    rc, depth, K = cast(np.array([140.0, 250.0]), np.array(2.0), _K)
    p = geometry.pixel_to_cam(rc, depth, K)
    assert p.dtype == dtype and isinstance(p, np.ndarray) == (dtype == np.float64)
    np.testing.assert_allclose(p, [4.0, 1.0, 2.0], rtol=1e-6)
    # depth 1 is the viewing ray at z = 1; a second call under jit gives the same numbers.
    ray = jax.jit(geometry.pixel_to_cam)(jnp.asarray(rc), 1.0, jnp.asarray(K))
    np.testing.assert_allclose(ray, [2.0, 0.5, 1.0], rtol=1e-6)


@pytest.mark.parametrize("cast, dtype", _BACKENDS)
def test_depth_points_and_normals_of_a_plane(cast, dtype):
    # A 3 x 4 depth map of the plane z = 2 with f = 1, c = 0: pixel (r, c) centre lifts to
    # ((c + 0.5) * 2, (r + 0.5) * 2, 2); its normal faces the camera (0, 0, -1), also on the
    # border (one-sided differences), and (0, 0, 1) seen from behind (eye at z = 5).
    depth, K, eye = cast(np.full((3, 4), 2.0), np.eye(3), np.zeros(3))
    p = geometry.depth_points(depth, K)
    assert p.shape == (3, 4, 3) and p.dtype == dtype
    np.testing.assert_allclose(p[2, 1], [3.0, 5.0, 2.0])
    n, ok = geometry.surface_normals(p, eye)
    assert n.dtype == dtype and bool(np.all(ok))
    np.testing.assert_allclose(n, np.broadcast_to([0.0, 0.0, -1.0], (3, 4, 3)), atol=1e-7)
    n_back, _ = geometry.surface_normals(p, eye + np.array([0.0, 0.0, 5.0], dtype))
    np.testing.assert_allclose(n_back[..., 2], 1.0)
    # World frame: the camera moved 1 m along +x: points shift, normals do not.
    W = np.eye(4)
    W[0, 3] = 1.0
    pw = geometry.depth_points(depth, K, cast(W)[0])
    np.testing.assert_allclose(pw[2, 1], [4.0, 5.0, 2.0])
    # All points equal: degenerate, flagged.
    _, ok0 = geometry.surface_normals(cast(np.ones((3, 4, 3)))[0], eye)
    assert not bool(np.any(ok0))


@pytest.mark.parametrize("cast, dtype", _BACKENDS)
def test_approach_perpendicular_move_direction_hand_worked(cast, dtype):
    normal, noise = cast(np.array([0.0, 0.0, 1.0]), np.array([0.05, 0.0, 0.0]))
    z = geometry.approach_axis(normal, noise)  # (0.05, 0, -1) / sqrt(1.0025)
    assert z.dtype == dtype
    np.testing.assert_allclose(z, np.array([0.05, 0.0, -1.0]) / np.sqrt(1.0025), rtol=1e-6)
    v, zz = cast(np.array([[3.0, 4.0, 5.0], [1.0, 1.0, 0.0]]), np.array([[0.0, 0.0, 1.0],
                                                                       [1.0, 0.0, 0.0]]))
    np.testing.assert_allclose(geometry.perpendicular(v, zz), [[0.6, 0.8, 0.0], [0, 1.0, 0]],
                               atol=1e-7)
    axis, anchor, point = cast(np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]),
                               np.array([[3.0, 0.0, 0.5], [1.0, 2.0, 0.0]]))
    # Hinge about z through (1, 0, 0): z x (2, 0, .5) -> (0, 1, 0); z x (0, 2, 0) -> (-1, 0, 0);
    # a push (sign -1) reverses them; a slide moves along the axis.
    hinge = geometry.move_direction(axis, anchor, point, False, -1.0)
    assert hinge.dtype == dtype
    np.testing.assert_allclose(hinge, [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0]], atol=1e-7)
    slide = geometry.move_direction(axis, anchor, point, True, 1.0)
    np.testing.assert_allclose(slide, [[0.0, 0.0, 1.0]] * 2)
    jitted = jax.jit(geometry.move_direction)(*(jnp.asarray(x) for x in (axis, anchor, point)),
                                              jnp.array(False), jnp.float32(-1.0))
    np.testing.assert_allclose(jitted, hinge, atol=1e-7)


def _rz(deg):
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def test_interpolate_rotation_hand_worked():
    """I to 90 deg about z: halfway is 45 deg about z; the ends are the inputs; a turn of
    270 deg the long way round is taken as 90 deg the short way (w >= 0)."""
    out = geometry.interpolate_rotation(jnp.eye(3), jnp.asarray(_rz(90)),
                                        jnp.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(out, np.stack([np.eye(3), _rz(45), _rz(90)]), atol=1e-6)
    # from 30 deg to -60 deg about z (= +300): a third of the way is 0 deg, not 120
    out = geometry.interpolate_rotation(jnp.asarray(_rz(30)), jnp.asarray(_rz(-60)),
                                        jnp.array(1 / 3))
    np.testing.assert_allclose(out, np.eye(3), atol=1e-6)
    # about x by 60 deg from a non-identity start: r0 @ Rx(a * 60)
    rx = np.array([[1, 0, 0], [0, 0.5, -np.sqrt(3) / 2], [0, np.sqrt(3) / 2, 0.5]])
    out = geometry.interpolate_rotation(jnp.asarray(_rz(30)), jnp.asarray(_rz(30) @ rx),
                                        jnp.array(1.0))
    np.testing.assert_allclose(out, _rz(30) @ rx, atol=1e-6)


def test_rotation_between_poses_hand_worked():
    """Two gripper poses -> the turn between them (axis, pivot nearest p1, angle)."""
    f = lambda *v: jnp.asarray(v, jnp.float32)  # noqa: E731
    # a quarter turn about +z through the origin: (1, 0, 0) facing -x -> (0, 1, 0) facing -y
    ax, pv, an = geometry.rotation_between_poses(f(1, 0, 0), f(-1, 0, 0), f(0, 0, 1),
                                                 f(0, 1, 0), f(0, -1, 0), f(0, 0, 1))
    np.testing.assert_allclose(ax, [0, 0, 1], atol=1e-6)
    np.testing.assert_allclose(pv, [0, 0, 0], atol=1e-6)
    np.testing.assert_allclose(an, np.pi / 2, atol=1e-6)
    # -0.3 rad about +x through (1, 1, 0.5), i.e. 0.3 rad about -x: the contact 0.2 m from
    # the axis along +y goes to (1, 1 + 0.2 cos 0.3, 0.5 - 0.2 sin 0.3); z = -z_w turns to
    # (0, -sin 0.3, -cos 0.3), y = +x stays
    c, s = np.cos(0.3), np.sin(0.3)
    p2, z2 = f(1, 1 + 0.2 * c, 0.5 - 0.2 * s), f(0, -s, -c)
    ax, pv, an = geometry.rotation_between_poses(f(1, 1.2, 0.5), f(0, 0, -1), f(1, 0, 0),
                                                 p2, z2, f(1, 0, 0))
    np.testing.assert_allclose(ax, [-1, 0, 0], atol=1e-6)
    np.testing.assert_allclose(pv, [1, 1, 0.5], atol=1e-5)
    np.testing.assert_allclose(an, 0.3, atol=1e-6)
    # a slide along the axis is not a turn: dropped, the same axis, pivot and angle
    ax2, pv2, an2 = geometry.rotation_between_poses(f(1, 1.2, 0.5), f(0, 0, -1), f(1, 0, 0),
                                                    p2 + f(0.05, 0, 0), z2, f(1, 0, 0))
    np.testing.assert_allclose(np.stack([ax2, pv2]), np.stack([ax, pv]), atol=1e-5)
    np.testing.assert_allclose(an2, an, atol=1e-6)
    # no turn: angle 0, pivot = p1
    ax, pv, an = geometry.rotation_between_poses(f(1, 2, 3), f(0, 0, -1), f(1, 0, 0),
                                                 f(1, 2, 3.1), f(0, 0, -1), f(1, 0, 0))
    np.testing.assert_allclose(an, 0.0, atol=1e-6)
    np.testing.assert_allclose(pv, [1, 2, 3], atol=1e-6)
