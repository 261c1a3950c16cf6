"""Camera, frame and gripper-rotation math (jnp; back-projection and GT pieces dtype-generic)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax import constants
from crayon_jax.types import Camera, Pose

_EPS = 1e-9


def _xp(*arrays):
    """The array namespace of the inputs: ``jax.numpy`` if any is a jax array (a tracer too),
    else numpy. The dtype-generic functions below use it, so host callers (data generation,
    float64) and jitted callers (trial samplers, float32) share one copy of the math and each
    keeps its own dtype: the host numbers were float64 before there was one copy, and the
    datasets and extraction results they feed are bitwise the same as then."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def _unit(v, xp, eps: float = _EPS):
    """``v / max(|v|, eps)`` along the last axis, in namespace ``xp``."""
    return v / xp.maximum(xp.linalg.norm(v, axis=-1, keepdims=True), eps)


def intrinsics(
    fovy_deg: float = constants.FOVY_DEG,
    height: int = constants.IMAGE_SIZE,
    width: int = constants.IMAGE_SIZE,
) -> jax.Array:
    """Pinhole intrinsics for a vertical field of view.

    Args:
      fovy_deg: vertical field of view in degrees.
      height, width: image size in pixels.

    Returns:
      K ``[3, 3]`` with f = (height/2) / tan(fovy/2), principal point at the image centre in
      continuous pixel coordinates (pixel (r, c) covers [r, r+1) x [c, c+1)).
    """
    f = (height / 2.0) / jnp.tan(jnp.deg2rad(fovy_deg) / 2.0)
    return jnp.array([[f, 0.0, width / 2.0], [0.0, f, height / 2.0], [0.0, 0.0, 1.0]])


def normalize(v: jax.Array, axis: int = -1) -> jax.Array:
    """Unit vector along ``axis`` (zero vectors stay zero)."""
    n = jnp.linalg.norm(v, axis=axis, keepdims=True)
    return v / jnp.maximum(n, _EPS)


def look_at(eye: jax.Array, target: jax.Array, world_up: jax.Array | None = None) -> jax.Array:
    """Camera pose looking from ``eye`` at ``target`` (OpenCV axes: x right, y down, z forward).

    Args:
      eye: camera position ``[..., 3]``.
      target: point looked at ``[..., 3]``.
      world_up: up direction ``[3]`` (default +z).

    Returns:
      world_from_cam ``[..., 4, 4]``.
    """
    if world_up is None:
        world_up = jnp.array([0.0, 0.0, 1.0])
    z = normalize(target - eye)
    x = normalize(jnp.cross(z, jnp.broadcast_to(world_up, z.shape)))
    y = jnp.cross(z, x)
    rot = jnp.stack([x, y, z], axis=-1)
    top = jnp.concatenate([rot, eye[..., :, None]], axis=-1)
    bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0]), top.shape[:-2] + (1, 4))
    return jnp.concatenate([top, bottom], axis=-2)


def spherical_eye(
    distance: jax.Array,
    azimuth: jax.Array,
    elevation: jax.Array,
    front_azimuth: float = jnp.pi,
) -> jax.Array:
    """Camera position on a sphere around the origin.

    Args:
      distance: radius ``[...]`` (m).
      azimuth: angle about +z relative to the object's front ``[...]`` (rad).
      elevation: angle above the xy-plane ``[...]`` (rad).
      front_azimuth: azimuth of the object's front; PartNet front is -x, i.e. pi.

    Returns:
      eye ``[..., 3]``.
    """
    az = front_azimuth + azimuth
    ce = jnp.cos(elevation)
    return jnp.stack(
        [distance * ce * jnp.cos(az), distance * ce * jnp.sin(az), distance * jnp.sin(elevation)],
        axis=-1,
    )


def make_camera(
    distance: jax.Array,
    azimuth: jax.Array,
    elevation: jax.Array,
    target: jax.Array | None = None,
) -> Camera:
    """Protocol camera (336x336, fovy 35 deg) looking at ``target`` (default origin).

    Args:
      distance, azimuth, elevation: spherical placement, see ``spherical_eye`` ``[...]``.
      target: look-at point ``[..., 3]``.

    Returns:
      Camera with ``K [..., 3, 3]`` and ``world_from_cam [..., 4, 4]``.
    """
    eye = spherical_eye(distance, azimuth, elevation)
    if target is None:
        target = jnp.zeros_like(eye)
    pose = look_at(eye, target)
    K = jnp.broadcast_to(intrinsics(), pose.shape[:-2] + (3, 3))
    return Camera(K=K, world_from_cam=pose)


def sample_camera(
    key: jax.Array,
    scale: float | jax.Array,
    distance_range: tuple[float, float] = (4.5, 5.5),
    elevation_deg: tuple[float, float] = (30.0, 60.0),
    azimuth_deg: float = 45.0,
) -> Camera:
    """Samples one protocol camera (PROTOCOL.md §1).

    Args:
      key: PRNG key.
      scale: object scale s; distance is U(4.5, 5.5) * s.
      distance_range, elevation_deg, azimuth_deg: sampling ranges.

    Returns:
      Camera (unbatched; vmap over keys for a batch).
    """
    k1, k2, k3 = jax.random.split(key, 3)
    dist = jax.random.uniform(k1, (), minval=distance_range[0], maxval=distance_range[1]) * scale
    elev = jnp.deg2rad(jax.random.uniform(k2, (), minval=elevation_deg[0], maxval=elevation_deg[1]))
    azim = jnp.deg2rad(jax.random.uniform(k3, (), minval=-azimuth_deg, maxval=azimuth_deg))
    return make_camera(dist, azim, elev)


def world_to_cam(points: jax.Array, camera: Camera) -> jax.Array:
    """World points ``[..., 3]`` to camera coordinates ``[..., 3]``."""
    rot = camera.world_from_cam[..., :3, :3]
    t = camera.world_from_cam[..., :3, 3]
    return jnp.einsum("...ji,...j->...i", rot, points - t)


def cam_to_world(points: jax.Array, camera: Camera) -> jax.Array:
    """Camera-frame points ``[..., 3]`` to world coordinates ``[..., 3]``."""
    rot = camera.world_from_cam[..., :3, :3]
    t = camera.world_from_cam[..., :3, 3]
    return jnp.einsum("...ij,...j->...i", rot, points) + t


def dirs_world_to_cam(vectors: jax.Array, camera: Camera) -> jax.Array:
    """Rotates world directions ``[..., 3]`` into the camera frame (no translation)."""
    rot = camera.world_from_cam[..., :3, :3]
    return jnp.einsum("...ji,...j->...i", rot, vectors)


def dirs_cam_to_world(vectors: jax.Array, camera: Camera) -> jax.Array:
    """Rotates camera-frame directions ``[..., 3]`` into the world frame."""
    rot = camera.world_from_cam[..., :3, :3]
    return jnp.einsum("...ij,...j->...i", rot, vectors)


def project_cam(points_cam: jax.Array, K: jax.Array) -> jax.Array:
    """Projects camera-frame points (OpenCV axes) to continuous pixel (row, col).

    The single pinhole projection of the project: ``project`` (world points), prompt drawing and
    the projection loss all call it.

    Args:
      points_cam: ``[..., 3]`` camera-frame points (z forward, > 0 in front of the camera).
      K: intrinsics ``[..., 3, 3]`` (broadcastable).

    Returns:
      rowcol ``[..., 2]`` continuous (pixel (r, c) spans [r, r+1) x [c, c+1)).
    """
    z = points_cam[..., 2]
    zs = jnp.where(jnp.abs(z) < _EPS, _EPS, z)
    col = K[..., 0, 0] * points_cam[..., 0] / zs + K[..., 0, 2]
    row = K[..., 1, 1] * points_cam[..., 1] / zs + K[..., 1, 2]
    return jnp.stack([row, col], axis=-1)


def project(points: jax.Array, camera: Camera) -> tuple[jax.Array, jax.Array]:
    """Projects world points to continuous pixel coordinates.

    Args:
      points: world points ``[..., 3]``.
      camera: Camera (broadcastable to the points' batch shape).

    Returns:
      rowcol ``[..., 2]`` as (row, col), continuous (pixel (r, c) spans [r, r+1) x [c, c+1),
      so its centre is (r + 0.5, c + 0.5)); depth ``[...]`` = camera-frame z (m).
    """
    pc = world_to_cam(points, camera)
    return project_cam(pc, camera.K), pc[..., 2]


def stroke_vector(contact_cam: jax.Array, direction_cam: jax.Array, K: jax.Array,
                  length: float) -> jax.Array:
    """Image-plane vector of a prompt stroke: from the contact's projection to that of
    ``contact + length * direction`` (PROTOCOL.md §6).

    Shared by prompt drawing (``prompts.draw``) and the projection loss (``losses``), so drawn
    prompts and training targets use the same numbers.

    Args:
      contact_cam: contact point P ``[..., 3]`` in the camera frame.
      direction_cam: 3D direction ``[..., 3]`` in the camera frame (signed: e.g. ``-z`` for the
        red stroke).
      K: intrinsics ``[..., 3, 3]``.
      length: metres along ``direction_cam``.

    Returns:
      ``[..., 2]`` pixel offset (drow, dcol).
    """
    return project_cam(contact_cam + length * direction_cam, K) - project_cam(contact_cam, K)


def pixel_to_cam(rowcol, depth, K):
    """The one back-projection: continuous (row, col) + camera z to a camera-frame point.

    Dtype-generic (numpy in, numpy out; any jax array in, jnp out). ``depth = 1`` gives the
    pixel's viewing ray scaled to z = 1.

    Args:
      rowcol: ``[..., 2]`` continuous pixel position (a pixel's centre is its index + 0.5).
      depth: camera-frame z ``[...]`` (broadcastable to ``rowcol[..., 0]``).
      K: intrinsics ``[..., 3, 3]`` (broadcastable).

    Returns:
      ``[..., 3]`` OpenCV camera-frame point (x right, y down, z forward).
    """
    xp = _xp(rowcol, depth, K)
    x = (rowcol[..., 1] - K[..., 0, 2]) / K[..., 0, 0] * depth
    y = (rowcol[..., 0] - K[..., 1, 2]) / K[..., 1, 1] * depth
    return xp.stack([x, y, xp.broadcast_to(depth, x.shape)], axis=-1)


def depth_points(depth, K, world_from_cam=None):
    """Back-projected centres of every pixel of a depth map (dtype-generic, ``pixel_to_cam``).

    Args:
      depth: ``[H, W]`` metric camera-frame z.
      K: intrinsics ``[3, 3]``.
      world_from_cam: ``[4, 4]`` camera pose, or None for camera-frame points.

    Returns:
      ``[H, W, 3]`` points (world frame if ``world_from_cam`` is given, else camera frame).
    """
    xp = _xp(depth, K, world_from_cam)
    h, w = depth.shape
    rr, cc = xp.mgrid[:h, :w]
    pc = pixel_to_cam(xp.stack([rr + 0.5, cc + 0.5], -1), depth, K)
    if world_from_cam is None:
        return pc
    return pc @ world_from_cam[:3, :3].T + world_from_cam[:3, 3]


def surface_normals(points, eye, eps: float = 1e-12):
    """Unit surface normals of a grid of points, turned to face ``eye`` (dtype-generic).

    The cross product of the central differences along columns and rows (one-sided at the
    image border, as ``gradient`` does), so only observed surface is used. The normal of a
    depth map seen from its camera is ``surface_normals(depth_points(depth, K), 0)``.

    Args:
      points: ``[H, W, 3]`` (any frame); eye: the viewpoint ``[3]`` in the same frame.
      eps: the length below which a normal is degenerate (returned as zero-ish, flagged).

    Returns:
      (normals ``[H, W, 3]``, ``nondegenerate [H, W]`` bool: the cross product is longer than
      ``eps``).
    """
    xp = _xp(points, eye)
    n = xp.cross(xp.gradient(points, axis=1), xp.gradient(points, axis=0))
    norm = xp.linalg.norm(n, axis=-1, keepdims=True)
    n = n / xp.maximum(norm, eps)
    away = xp.sum(n * (points - eye), -1, keepdims=True) > 0
    return xp.where(away, -n, n), norm[..., 0] > eps


def approach_axis(normal, noise):
    """PROTOCOL.md §4's approach: z = normalise(-normal + noise), noise ~ U(-a, a)^3 drawn by the
    caller (dtype-generic). Args: normal, noise ``[..., 3]``. Returns: unit z ``[..., 3]``."""
    xp = _xp(normal, noise)
    return _unit(-normal + noise, xp)


def perpendicular(v, z):
    """The unit part of ``v`` perpendicular to the unit ``z`` (one Gram-Schmidt step,
    dtype-generic): a random ``v`` gives PROTOCOL.md §4's random y. Args: v, z ``[..., 3]``.
    Returns: ``[..., 3]``."""
    xp = _xp(v, z)
    return _unit(v - xp.sum(v * z, -1, keepdims=True) * z, xp)


def move_direction(axis, anchor, point, slide, task_sign):
    """The moving direction M of a point on the target link (dtype-generic).

    Prismatic: the joint axis; revolute: the arc tangent ``normalise(axis x (point - anchor))``;
    both times the task sign (+1 opens / pulls, -1 closes / pushes).

    Args:
      axis: joint axis ``[3]`` (MuJoCo ``xaxis``, unit); anchor: joint anchor ``[3]``;
      point: ``[..., 3]``; slide: bool (may be traced); task_sign: ``[]`` or ``[..., 1]``.

    Returns:
      ``[..., 3]``.
    """
    xp = _xp(axis, anchor, point, slide, task_sign)
    arc = _unit(xp.cross(axis, point - anchor), xp)
    return xp.where(slide, axis, arc) * task_sign


def unproject(rowcol: jax.Array, depth: jax.Array, camera: Camera) -> jax.Array:
    """Inverse of ``project``: continuous (row, col) ``[..., 2]`` + depth ``[...]`` to world."""
    return cam_to_world(pixel_to_cam(rowcol, depth, camera.K), camera)


def pixel_center(pixel: jax.Array) -> jax.Array:
    """Integer pixel index (row, col) ``[..., 2]`` to its continuous centre."""
    return pixel.astype(jnp.float32) + 0.5


def gripper_rotation(z: jax.Array, y: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Gripper rotation from approach z and finger axis y, re-orthonormalised.

    z is normalised; y is made orthogonal to z (Gram-Schmidt) and normalised; x = y cross z.

    Args:
      z: approach direction ``[..., 3]`` (into the surface).
      y: finger axis ``[..., 3]`` (need not be exactly orthogonal to z).

    Returns:
      rot ``[..., 3, 3]`` with columns (x, y, z), and ``valid [...]``: False where z is zero,
      y is (anti)parallel to z, or any input is non-finite.
    """
    finite = jnp.all(jnp.isfinite(z), -1) & jnp.all(jnp.isfinite(y), -1)
    z = jnp.where(jnp.isfinite(z), z, 0.0)
    y = jnp.where(jnp.isfinite(y), y, 0.0)
    zn = jnp.linalg.norm(z, axis=-1)
    zu = z / jnp.maximum(zn, _EPS)[..., None]
    y_perp = y - jnp.sum(y * zu, -1, keepdims=True) * zu
    yn = jnp.linalg.norm(y_perp, axis=-1)
    yu = y_perp / jnp.maximum(yn, _EPS)[..., None]
    xu = jnp.cross(yu, zu)
    valid = finite & (zn > 1e-6) & (yn > 1e-3 * jnp.maximum(jnp.linalg.norm(y, axis=-1), _EPS))
    rot = jnp.stack([xu, yu, zu], axis=-1)
    eye = jnp.broadcast_to(jnp.eye(3), rot.shape)
    return jnp.where(valid[..., None, None], rot, eye), valid


def cam_to_mujoco_quat(world_from_cam: jax.Array) -> jax.Array:
    """MuJoCo camera orientation quaternion (w, x, y, z) for an OpenCV camera pose.

    MuJoCo cameras look along their -z with +y up, so R_mj = R_cv @ diag(1, -1, -1).

    Args:
      world_from_cam: ``[4, 4]`` (OpenCV convention).

    Returns:
      quaternion ``[4]``.
    """
    rot = world_from_cam[:3, :3] * jnp.array([1.0, -1.0, -1.0])
    return mat_to_quat(rot)


def mat_to_quat(rot: jax.Array) -> jax.Array:
    """Rotation matrix ``[3, 3]`` to unit quaternion (w, x, y, z) (branch-free, Shepperd)."""
    m = rot
    t = jnp.trace(m)
    cands = jnp.stack(
        [
            jnp.array([1 + t, m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]]),
            jnp.array([m[2, 1] - m[1, 2], 1 + m[0, 0] - m[1, 1] - m[2, 2], m[0, 1] + m[1, 0],
                       m[0, 2] + m[2, 0]]),
            jnp.array([m[0, 2] - m[2, 0], m[0, 1] + m[1, 0], 1 - m[0, 0] + m[1, 1] - m[2, 2],
                       m[1, 2] + m[2, 1]]),
            jnp.array([m[1, 0] - m[0, 1], m[0, 2] + m[2, 0], m[1, 2] + m[2, 1],
                       1 - m[0, 0] - m[1, 1] + m[2, 2]]),
        ]
    )
    diag = jnp.array([t, m[0, 0], m[1, 1], m[2, 2]])
    q = cands[jnp.argmax(diag)]
    q = q / jnp.linalg.norm(q)
    return q * jnp.sign(jnp.where(q[0] == 0, 1.0, q[0]))


def axis_angle_matrix(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Rotation matrix about a unit ``axis [..., 3]`` by ``angle [...]`` rad (Rodrigues)."""
    a = normalize(axis)
    x, y, z = a[..., 0], a[..., 1], a[..., 2]
    zero = jnp.zeros_like(x)
    k = jnp.stack([jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1),
                   jnp.stack([-y, x, zero], -1)], -2)
    s, c = jnp.sin(angle)[..., None, None], jnp.cos(angle)[..., None, None]
    return jnp.eye(3) + s * k + (1 - c) * (k @ k)


def interpolate_rotation(r0: jax.Array, r1: jax.Array, a: jax.Array) -> jax.Array:
    """Rotations ``a`` of the way from ``r0`` to ``r1`` along the shortest arc.

    ``r0 exp(a log(r0^T r1))``: the relative rotation's axis-angle from its quaternion (w >= 0,
    so the turn is at most pi), scaled by ``a``.

    Args:
      r0, r1: rotations ``[3, 3]``; a: fractions ``[...]`` (0 gives r0, 1 gives r1).

    Returns:
      ``[..., 3, 3]`` (e.g. r0 = I, r1 = 90 deg about z, a = 0.5: 45 deg about z).
    """
    axis, angle = rotation_axis_angle(r0.T @ r1)
    return r0 @ axis_angle_matrix(axis, jnp.asarray(a) * angle)


def rotation_axis_angle(rot: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Axis and angle of a rotation ``[3, 3]``: unit axis ``[3]``, angle in [0, pi] ``[]``.

    From its quaternion (w >= 0); the axis is +z where the angle is ~0 (any axis would do).
    """
    q = mat_to_quat(rot)
    s = jnp.linalg.norm(q[1:])
    angle = 2.0 * jnp.arctan2(s, q[0])
    axis = jnp.where(s > 1e-9, q[1:] / jnp.maximum(s, 1e-9), jnp.array([0.0, 0.0, 1.0]))
    return axis, angle


def rotation_between_poses(p1: jax.Array, z1: jax.Array, y1: jax.Array, p2: jax.Array,
                           z2: jax.Array, y2: jax.Array) -> tuple[jax.Array, jax.Array,
                                                                  jax.Array]:
    """The rigid turn that takes gripper pose 1 to gripper pose 2 (one pose pair).

    The hand frames are ``gripper_rotation(z, y)``; the turn is ``R = R2 R1^T`` (so
    ``R R1 = R2``) about a line through ``pivot``: ``R (p1 - pivot) + pivot = p2`` solved in
    the least-squares sense, since only the part of ``p2 - R p1`` across the axis can come
    from a turn (the part along it is dropped). The pivot returned is the axis point nearest
    ``p1``; where the angle is below 1e-4 rad the axis is undetermined and the pivot is p1.

    Args:
      p1, z1, y1: contact point, approach z and finger axis y of pose 1 ``[3]`` (world).
      p2, z2, y2: the same of pose 2 ``[3]``.

    Returns:
      (unit axis ``[3]``, pivot ``[3]``, angle ``[]`` in [0, pi], right-handed about axis).
    """
    r1, _ = gripper_rotation(z1, y1)
    r2, _ = gripper_rotation(z2, y2)
    rot = r2 @ r1.T
    axis, angle = rotation_axis_angle(rot)
    # (I - R) c = p2 - R p1: (I - R) is invertible across the axis; along it, c is free
    a = jnp.eye(3) - rot
    b = p2 - rot @ p1
    c = jnp.linalg.pinv(a, rtol=1e-6) @ b
    c = c + axis * jnp.dot(p1 - c, axis)
    turned = angle > 1e-4
    return axis, jnp.where(turned, c, p1), angle


def perturb_pose(key: jax.Array, pose: Pose, distance: float, angle: float) -> Pose:
    """A pose with its contact moved and its gripper frame tilted by fixed amounts.

    The contact moves ``distance`` along a uniformly random direction; z and y rotate together
    by ``angle`` about a random axis perpendicular to z (so z tilts by exactly ``angle``); M is
    kept. Used for the robustness filter of eval trial sets and the sensitivity curve.

    Args:
      key: PRNG key; pose: unbatched Pose (world frame); distance: metres; angle: radians.

    Returns:
      the perturbed Pose.
    """
    k1, k2 = jax.random.split(key)
    u = normalize(jax.random.normal(k1, (3,)))
    z = normalize(pose.up)
    a = jax.random.normal(k2, (3,))
    axis = normalize(a - (a @ z) * z)
    rot = axis_angle_matrix(axis, jnp.asarray(angle, z.dtype))
    return pose.replace(contact=pose.contact + distance * u, up=rot @ z, forward=rot @ pose.forward)
