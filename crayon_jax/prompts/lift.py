"""2D prompt / predicted directions + observed depth -> 3D contact point and gripper rotation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax import constants, geometry
from crayon_jax.padded import jit_padded
from crayon_jax.types import Camera, Pose, PosePrediction, Prompt

_EPS = 1e-9


def lift_point(rowcol: jax.Array, depth: jax.Array, camera: Camera
               ) -> tuple[jax.Array, jax.Array]:
    """Contact pixel + depth -> 3D point (pure jnp, via ``geometry.unproject``).

    Args:
      rowcol: continuous (row, col) ``[..., 2]``; an integer pixel index means its corner, so
        pass ``pixel + 0.5`` for a pixel centre.
      depth: camera-frame z ``[...]`` (m).
      camera: Camera.

    Returns:
      (point_cam ``[..., 3]`` OpenCV camera frame, point_world ``[..., 3]``).
    """
    world = geometry.unproject(rowcol, depth, camera)
    return geometry.world_to_cam(world, camera), world


def depth_at(depth_map: np.ndarray, rowcol, mode: str = "nearest", far: float = 1e3,
             max_rel_jump: float = 0.05) -> tuple[float, bool]:
    """Reads the depth map at a continuous pixel position (host).

    Args:
      depth_map: ``[H, W]`` metric camera-frame z.
      rowcol: continuous (row, col).
      mode: "nearest" (the pixel containing the point) or "plane": bilinear interpolation of
        inverse depth between the four nearest pixel centres, exact on planar surfaces; it
        falls back to nearest across depth edges (neighbours differing by > ``max_rel_jump``).
      far: depths at or beyond this are background.

    Returns:
      (depth, valid): valid is False outside the image, on background, or non-finite depth.
    """
    d = np.asarray(depth_map, np.float64)
    h, w = d.shape
    r, c = float(rowcol[0]), float(rowcol[1])
    ri, ci = int(np.floor(r)), int(np.floor(c))
    if not (0 <= ri < h and 0 <= ci < w):
        return float("nan"), False
    z = d[ri, ci]
    if mode == "plane":
        r0 = int(np.clip(np.floor(r - 0.5), 0, h - 2))
        c0 = int(np.clip(np.floor(c - 0.5), 0, w - 2))
        patch = d[r0:r0 + 2, c0:c0 + 2]
        if np.all(np.isfinite(patch)) and np.all(patch > 0) and np.all(patch < far) and (
                patch.max() - patch.min() <= max_rel_jump * patch.min()):
            fr = np.clip(r - 0.5 - r0, 0.0, 1.0)
            fc = np.clip(c - 0.5 - c0, 0.0, 1.0)
            inv = 1.0 / patch
            top = inv[0, 0] * (1 - fc) + inv[0, 1] * fc
            bot = inv[1, 0] * (1 - fc) + inv[1, 1] * fc
            z = 1.0 / (top * (1 - fr) + bot * fr)
    elif mode != "nearest":
        raise ValueError(f"unknown depth mode {mode!r}; expected 'nearest' or 'plane'")
    ok = bool(np.isfinite(z) and 0 < z < far)
    return float(z), ok


def depth_normals(depth_map: jax.Array, K: jax.Array) -> jax.Array:
    """Observed camera-frame surface normals from a depth map (pure jnp).

    Central differences of the back-projected pixel centres; each normal is turned to face the
    camera (the visible side of a surface), so it is the outward normal of what is seen.

    Args:
      depth_map: ``[H, W]`` metric z.
      K: intrinsics ``[3, 3]``.

    Returns:
      unit normals ``[H, W, 3]`` (OpenCV camera frame).
    """
    depth_map, K = jnp.asarray(depth_map), jnp.asarray(K)
    return geometry.surface_normals(geometry.depth_points(depth_map, K), 0.0)[0]


def rotation_from_directions(z_cam: jax.Array, y_cam: jax.Array, camera: Camera,
                             normal_cam: jax.Array | None = None
                             ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Predicted camera-frame z (approach) and y (finger axis) -> world gripper rotation.

    Strict: no privileged information. The only sign rule is optional and uses an *observed*
    normal (e.g. ``depth_normals`` at the contact): z points into the surface, so z is flipped
    when ``z . n > 0``. The released code flips by the ground-truth normal instead
    (reference/released_code.md §5), which this never does.

    Args:
      z_cam, y_cam: ``[..., 3]`` camera-frame directions (need not be unit or orthogonal).
      camera: Camera.
      normal_cam: observed outward normal ``[..., 3]`` at the contact, or None (no sign rule).

    Returns:
      (rot ``[..., 3, 3]`` world, columns x, y, z re-orthonormalised by
      ``geometry.gripper_rotation``; valid ``[...]``; flipped ``[...]`` bool).
    """
    z_cam = jnp.asarray(z_cam, jnp.float32)
    flipped = jnp.zeros(z_cam.shape[:-1], bool)
    if normal_cam is not None:
        flipped = jnp.sum(z_cam * normal_cam, -1) > 0
        z_cam = jnp.where(flipped[..., None], -z_cam, z_cam)
    z_w = geometry.dirs_cam_to_world(z_cam, camera)
    y_w = geometry.dirs_cam_to_world(jnp.asarray(y_cam, jnp.float32), camera)
    rot, valid = geometry.gripper_rotation(z_w, y_w)
    return rot, valid, flipped


def lift_stroke(contact_cam: jax.Array, offset_px: jax.Array, K: jax.Array,
                length: float = constants.STROKE_LENGTH_M) -> tuple[jax.Array, jax.Array]:
    """The two 3D directions whose stroke would be drawn as ``offset_px`` (pure jnp).

    Inverse of ``geometry.stroke_vector``: the stroke end is the projection of
    ``P + length * v``; that point lies on the end pixel's ray and ``length`` from P, so v is
    one of (up to) two ray-sphere intersections. When the ray misses the sphere (a stroke too
    long for ``length`` at this depth, e.g. from noise), the closest ray point is used.

    Args:
      contact_cam: P ``[..., 3]`` camera frame.
      offset_px: (drow, dcol) ``[..., 2]`` from the contact pixel to the stroke end.
      K: intrinsics ``[..., 3, 3]``.
      length: metres the stroke spans in 3D (0.13 for red and green).

    Returns:
      (candidates ``[..., 2, 3]`` unit directions, near solution first; exact ``[...]``: the
      ray met the sphere).
    """
    rc = geometry.project_cam(contact_cam, K) + offset_px
    ray = geometry.normalize(geometry.pixel_to_cam(rc, jnp.ones_like(rc[..., 0]), K))
    b = jnp.sum(ray * contact_cam, -1)
    disc = b ** 2 - jnp.sum(contact_cam ** 2, -1) + length ** 2
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    t = jnp.stack([b - root, b + root], -1)  # [..., 2]
    q = t[..., None] * ray[..., None, :]
    v = geometry.normalize(q - contact_cam[..., None, :])
    return v, disc >= 0


def move_in_stroke_plane(p_cam: np.ndarray, move_px, K: np.ndarray,
                         prior_cam: np.ndarray | None = None) -> np.ndarray:
    """A 3D moving direction consistent with the yellow stroke's image direction (host).

    The stroke has a fixed length, so it fixes only the plane through the camera centre, P and
    the stroke end: every M in that plane with a positive component toward the stroke end
    draws the same stroke. Without a prior the direction perpendicular to the viewing ray is
    returned (parallel to the image plane at P); with ``prior_cam`` the prior's projection onto
    the plane is returned when it points toward the stroke end, else the perpendicular one.

    Args:
      p_cam: contact P ``[3]`` camera frame; move_px: stroke offset (drow, dcol) ``[2]``;
      K: intrinsics ``[3, 3]``; prior_cam: optional direction ``[3]`` (camera frame).

    Returns:
      unit M ``[3]`` (camera frame), zero if the stroke is degenerate.
    """
    K = np.asarray(K, np.float64)
    rc = np.asarray(geometry.project_cam(jnp.asarray(p_cam), jnp.asarray(K)), np.float64)
    end = rc + np.asarray(move_px, np.float64)
    ray_end = geometry.pixel_to_cam(end, 1.0, K)
    toward = ray_end * p_cam[2] - p_cam  # in the plane, toward the stroke end
    plane_n = np.cross(p_cam, ray_end)
    nn = np.linalg.norm(plane_n)
    if nn < _EPS:
        return np.zeros(3)
    plane_n /= nn
    m_cam = np.cross(plane_n, p_cam)
    m_cam /= max(np.linalg.norm(m_cam), _EPS)
    if np.dot(m_cam, toward) < 0:
        m_cam = -m_cam
    if prior_cam is not None:
        q = np.asarray(prior_cam, np.float64)
        q = q - np.dot(q, plane_n) * plane_n
        if np.linalg.norm(q) > 1e-6 and np.dot(q, toward) > 0:
            m_cam = q / np.linalg.norm(q)
    return m_cam


def _answer_to_world_rows(rc, z, dirs, camera):
    return lift_point(rc, z, camera)[1], tuple(geometry.dirs_cam_to_world(d, camera)
                                               for d in dirs)


# a policy's batch of answers (any size) to world frame: one compile per padded size
_answer_to_world = jit_padded(_answer_to_world_rows)


def pose_from_prediction(pred: PosePrediction, depth: np.ndarray, object_mask: np.ndarray,
                         camera: Camera) -> tuple[Pose, np.ndarray]:
    """A policy's answer + the observed depth -> world Pose, with prediction-stage reasons.

    The contact pixel is lifted with the depth at the pixel containing it (``depth_at``,
    nearest); the camera-frame z, y and M are rotated to the world frame as answered (no sign
    rule, no re-orthogonalisation: the rollout's ``gripper_rotation`` does that).

    Args:
      pred: batched PosePrediction ``[B]`` (host or device arrays).
      depth: ``[B, H, W]`` metric depth of the observed views.
      object_mask: ``[B, H, W]`` bool, pixels of the object.
      camera: batched Camera ``[B]``.

    Returns:
      (Pose ``[B]`` world frame, numpy leaves, NaN where the answer cannot be lifted;
      reason ``[B]`` int32: ``constants.REASON_ID`` of ``ok``, ``unparsed`` (answer outside
      the grammar), ``off_object`` (pixel outside the image or the object mask) or
      ``no_depth`` (no finite depth at the pixel)).
    """
    rc = np.asarray(pred.contact_px, np.float64)
    ok = np.asarray(pred.ok, bool)
    b = rc.shape[0]
    h, w = np.shape(depth)[1:]
    reason = np.zeros(b, np.int32)
    z = np.full(b, np.nan)
    for i in range(b):
        ri, ci = int(np.floor(rc[i, 0])), int(np.floor(rc[i, 1]))
        if not ok[i]:
            reason[i] = constants.REASON_ID["unparsed"]
        elif not (0 <= ri < h and 0 <= ci < w) or not object_mask[i][ri, ci]:
            reason[i] = constants.REASON_ID["off_object"]
        else:
            z[i], good = depth_at(depth[i], rc[i])
            if not good:
                reason[i] = constants.REASON_ID["no_depth"]
    p_w, dirs = _answer_to_world(rc, np.where(reason == 0, z, 1.0), tuple(
        np.asarray(getattr(pred, f)) for f in ("up", "forward", "move_dir")), camera)
    bad = (reason != 0)[:, None]
    dirs = [np.asarray(d, np.float64) for d in dirs]
    nan = lambda x: np.where(bad, np.nan, x)
    pose = Pose(contact=nan(np.asarray(p_w, np.float64)), up=nan(dirs[0]),
                forward=nan(dirs[1]), move_dir=nan(dirs[2]))
    return pose, reason


def pose_from_prompt(prompt: Prompt, depth_map: np.ndarray, camera: Camera,
                     depth_mode: str = "nearest") -> tuple[Pose, np.ndarray, dict]:
    """Lifts a 2D prompt to a 3D pose from observed depth only (no model; demo / oracle path).

    - contact: ``depth_at`` the contact pixel, ``lift_point``;
    - z: ``lift_stroke`` of the red stroke (it shows -z), the candidate pointing into the
      observed surface (``depth_normals``) is kept;
    - y: ``lift_stroke`` of the green stroke (shows -y), the candidate most perpendicular to z;
    - M: the yellow stroke is a fixed 10 px, so only its image direction is known; M is taken
      parallel to the image plane at P (in the stroke's back-projection plane, perpendicular
      to the viewing ray), a documented guess for display, not a measurement.
    A missing red stroke gives z = -observed normal; a missing green stroke gives an arbitrary
    y perpendicular to z; both are flagged invalid in the returned mask.

    Args:
      prompt: unbatched Prompt.
      depth_map: ``[H, W]`` metric depth of the same view.
      camera: unbatched Camera.
      depth_mode: see ``depth_at``.

    Returns:
      (Pose (world frame, numpy leaves), valid ``[4]`` (contact, z, y, M) bool, info dict with
      ``point_cam``, ``normal_cam``, ``depth``).
    """
    valid = np.asarray(prompt.valid, bool).copy()
    K = np.asarray(camera.K)
    rc = np.asarray(prompt.contact_px, np.float64)
    z_depth, ok = depth_at(depth_map, rc, depth_mode)
    valid[0] &= ok
    if not ok:
        z_depth = float(np.nanmedian(np.where(np.asarray(depth_map) < 1e3, depth_map, np.nan)))
    p_cam, p_w = (np.asarray(a, np.float64) for a in lift_point(jnp.asarray(rc), z_depth, camera))
    ri, ci = (int(np.clip(np.floor(v), 0, s - 1)) for v, s in zip(rc, np.shape(depth_map),
                                                                  strict=True))
    n = np.asarray(depth_normals(jnp.asarray(depth_map, jnp.float32), jnp.asarray(K)))[ri, ci]
    if valid[1]:
        cands, _ = lift_stroke(jnp.asarray(p_cam), jnp.asarray(prompt.up_px, jnp.float32), K)
        z_c = -np.asarray(cands)  # the red stroke shows -z
        z_cam = z_c[int(np.argmin(z_c @ n))]  # into the surface: most negative z . n
    else:
        z_cam = -n
    if valid[2]:
        cands, _ = lift_stroke(jnp.asarray(p_cam), jnp.asarray(prompt.forward_px, jnp.float32), K)
        y_c = -np.asarray(cands)
        y_cam = y_c[int(np.argmin(np.abs(y_c @ z_cam)))]
    else:
        a = np.array([1.0, 0, 0]) if abs(z_cam[0]) < 0.9 else np.array([0, 1.0, 0])
        y_cam = np.cross(z_cam, a)
    rot, rvalid, _ = rotation_from_directions(z_cam, y_cam, camera)
    rot = np.asarray(rot)
    if valid[3]:
        m_cam = move_in_stroke_plane(p_cam, prompt.move_px, K)
    else:
        m_cam = np.zeros(3)
    m_w = np.asarray(geometry.dirs_cam_to_world(jnp.asarray(m_cam), camera))
    valid[1] &= bool(rvalid)
    pose = Pose(contact=p_w, up=rot[:, 2], forward=rot[:, 1], move_dir=m_w)
    return pose, valid, dict(point_cam=p_cam, normal_cam=n, depth=z_depth)
