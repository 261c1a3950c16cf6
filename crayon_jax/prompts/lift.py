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
    # length^2 - |P|^2 + b^2, as length^2 - (P's squared distance to the ray): no cancellation
    # of two ~|P|^2 terms in float32
    perp = contact_cam - b[..., None] * ray
    disc = length ** 2 - jnp.sum(perp ** 2, -1)
    root = jnp.sqrt(jnp.maximum(disc, 0.0))
    t = jnp.stack([b - root, b + root], -1)  # [..., 2]
    q = t[..., None] * ray[..., None, :]
    v = geometry.normalize(q - contact_cam[..., None, :])
    return v, disc >= 0


def move_in_stroke_plane(p_cam: jax.Array, move_px: jax.Array, K: jax.Array,
                         prior_cam: jax.Array | None = None) -> jax.Array:
    """A 3D moving direction consistent with the yellow stroke's image direction (pure jnp).

    The stroke has a fixed length, so it fixes only the plane through the camera centre, P and
    the stroke end: every M in that plane with a positive component toward the stroke end
    draws the same stroke. Without a prior the direction perpendicular to the viewing ray is
    returned (parallel to the image plane at P); with ``prior_cam`` the prior's projection onto
    the plane is returned when it points toward the stroke end, else the perpendicular one (a
    zero prior is no prior).

    Args:
      p_cam: contact P ``[..., 3]`` camera frame; move_px: stroke offset (drow, dcol)
      ``[..., 2]``; K: intrinsics ``[..., 3, 3]``; prior_cam: optional direction ``[..., 3]``
      (camera frame).

    Returns:
      unit M ``[..., 3]`` (camera frame), zero where the stroke is degenerate.
    """
    p_cam = jnp.asarray(p_cam, jnp.float32)
    K = jnp.asarray(K, jnp.float32)
    end = geometry.project_cam(p_cam, K) + jnp.asarray(move_px, jnp.float32)
    ray_end = geometry.pixel_to_cam(end, jnp.ones_like(end[..., 0]), K)
    toward = ray_end * p_cam[..., 2:3] - p_cam  # in the plane, toward the stroke end
    plane_n = jnp.cross(p_cam, ray_end)
    nn = jnp.linalg.norm(plane_n, axis=-1, keepdims=True)
    plane_n = plane_n / jnp.maximum(nn, _EPS)
    m_cam = geometry.normalize(jnp.cross(plane_n, p_cam))
    m_cam = jnp.where(jnp.sum(m_cam * toward, -1, keepdims=True) < 0, -m_cam, m_cam)
    if prior_cam is not None:
        q = jnp.asarray(prior_cam, jnp.float32)
        q = q - jnp.sum(q * plane_n, -1, keepdims=True) * plane_n
        qn = jnp.linalg.norm(q, axis=-1, keepdims=True)
        use = (qn > 1e-6) & (jnp.sum(q * toward, -1, keepdims=True) > 0)
        m_cam = jnp.where(use, q / jnp.maximum(qn, _EPS), m_cam)
    return jnp.where(nn < _EPS, 0.0, m_cam)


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


def normal_at(depth_map: np.ndarray, rowcol, K: np.ndarray) -> np.ndarray:
    """``depth_normals(depth_map, K)`` at the pixel containing ``rowcol`` (clipped into the
    image), from that pixel's 3 x 3 neighbourhood alone (host, float32 as ``depth_normals``).

    The same back-projection and differences (central inside, one-sided on the image border:
    the neighbourhood is shifted inside the image and the pixel read at its place in it), so
    one pixel's normal costs nine points instead of the whole map's.

    Args:
      depth_map: ``[H, W]`` metric z (H, W >= 3); rowcol: continuous (row, col); K: ``[3, 3]``.

    Returns:
      unit outward normal ``[3]`` (OpenCV camera frame), float32.
    """
    d = np.asarray(depth_map, np.float32)
    h, w = d.shape
    ri, ci = (int(np.clip(np.floor(v), 0, s - 1)) for v, s in zip(rowcol, (h, w), strict=True))
    r0, c0 = min(max(ri - 1, 0), h - 3), min(max(ci - 1, 0), w - 3)
    rr, cc = np.mgrid[r0:r0 + 3, c0:c0 + 3].astype(np.float32)
    pts = geometry.pixel_to_cam(np.stack([rr + 0.5, cc + 0.5], -1), d[r0:r0 + 3, c0:c0 + 3],
                                np.asarray(K, np.float32))
    return geometry.surface_normals(pts, np.zeros(3, np.float32))[0][ri - r0, ci - c0]


def _prompt_rows(rc, z_depth, normal, up_px, forward_px, move_px, valid, sign, camera):
    """The jnp part of ``lift_prompts`` on rows ``[B]`` (its rules; ``sign`` 0: no M prior)."""
    def pick(cands, score):  # the candidate [B, 2, 3] of least score [B, 2]
        return jnp.take_along_axis(cands, jnp.argmin(score, -1)[:, None, None], 1)[:, 0]

    K = camera.K
    p_cam, p_w = lift_point(rc, z_depth, camera)
    z_c = -lift_stroke(p_cam, up_px, K)[0]  # the red stroke shows -z
    z_cam = jnp.where(valid[:, 1:2], pick(z_c, jnp.sum(z_c * normal[:, None], -1)), -normal)
    y_c = -lift_stroke(p_cam, forward_px, K)[0]
    a = jnp.where(jnp.abs(z_cam[:, :1]) < 0.9, jnp.array([1.0, 0, 0]), jnp.array([0, 1.0, 0]))
    y_cam = jnp.where(valid[:, 2:3], pick(y_c, jnp.abs(jnp.sum(y_c * z_cam[:, None], -1))),
                      jnp.cross(z_cam, a))
    rot, rvalid, _ = rotation_from_directions(z_cam, y_cam, camera)
    prior = -sign[:, None] * geometry.dirs_world_to_cam(rot[..., 2], camera)
    m_cam = jnp.where(valid[:, 3:4], move_in_stroke_plane(p_cam, move_px, K, prior), prior)
    return p_cam, p_w, rot, rvalid, geometry.dirs_cam_to_world(m_cam, camera)


_lift_prompt_rows = jit_padded(_prompt_rows)


def lift_prompts(prompts: Prompt, depth: np.ndarray, camera: Camera, task_sign=None,
                 depth_mode: str = "nearest") -> tuple[Pose, np.ndarray, dict]:
    """Lifts a batch of 2D prompts to 3D poses from observed depth only (no model).

    Per row, as ``pose_from_prompt`` says; one jitted program per padded batch size does the
    math of all rows (host work: the depth and the normal read at each contact pixel).

    Args:
      prompts: Prompt ``[B]`` (host leaves); depth: ``[B, H, W]`` metric depth of the views;
      camera: Camera ``[B]``.
      task_sign: None, or ``[B]`` +1 pull / -1 push: then M has a prior, -sign * z (the
        geometric policy's rule): the prior's projection onto the yellow stroke's plane where
        it agrees with the stroke (``move_in_stroke_plane``), the prior itself where the
        prompt has no yellow stroke. None: no prior, M zero without a yellow stroke.
      depth_mode: see ``depth_at``.

    Returns:
      (Pose ``[B]`` (world frame, float64 numpy leaves), valid ``[B, 4]`` (contact, z, y, M)
      bool, info dict with ``point_cam [B, 3]``, ``normal_cam [B, 3]``, ``depth [B]``).
    """
    rc = np.asarray(prompts.contact_px, np.float64).reshape(-1, 2)
    b = rc.shape[0]
    valid = np.asarray(prompts.valid, bool).reshape(b, 4).copy()
    K = np.broadcast_to(np.asarray(camera.K), (b, 3, 3))
    z = np.empty(b)
    normal = np.empty((b, 3), np.float32)
    for i in range(b):
        z[i], ok = depth_at(depth[i], rc[i], depth_mode)
        valid[i, 0] &= ok
        if not ok:
            z[i] = float(np.nanmedian(np.where(np.asarray(depth[i]) < 1e3, depth[i], np.nan)))
        normal[i] = normal_at(depth[i], rc[i], K[i])
    sign = np.zeros(b, np.float32) if task_sign is None else np.asarray(task_sign, np.float32)
    px = tuple(np.asarray(getattr(prompts, f), np.float32).reshape(b, 2)
               for f in ("up_px", "forward_px", "move_px"))
    p_cam, p_w, rot, rvalid, m_w = _lift_prompt_rows(rc, z, normal, *px, valid, sign, camera)
    valid[:, 1] &= rvalid
    f64 = lambda x: np.asarray(x, np.float64)
    pose = Pose(contact=f64(p_w), up=f64(rot[..., 2]), forward=f64(rot[..., 1]),
                move_dir=f64(m_w))
    return pose, valid, dict(point_cam=f64(p_cam), normal_cam=normal, depth=z)


def pose_from_prompt(prompt: Prompt, depth_map: np.ndarray, camera: Camera,
                     depth_mode: str = "nearest") -> tuple[Pose, np.ndarray, dict]:
    """Lifts a 2D prompt to a 3D pose from observed depth only (no model; demo / oracle path).

    - contact: ``depth_at`` the contact pixel, ``lift_point``;
    - z: ``lift_stroke`` of the red stroke (it shows -z), the candidate pointing into the
      observed surface (``normal_at``, the ``depth_normals`` at the pixel) is kept;
    - y: ``lift_stroke`` of the green stroke (shows -y), the candidate most perpendicular to z;
    - M: the yellow stroke is a fixed 10 px, so only its image direction is known; M is taken
      parallel to the image plane at P (in the stroke's back-projection plane, perpendicular
      to the viewing ray), a documented guess for display, not a measurement.
    A missing red stroke gives z = -observed normal; a missing green stroke gives an arbitrary
    y perpendicular to z; both are flagged invalid in the returned mask. A batch of prompts:
    ``lift_prompts`` (the same math, one program).

    Args:
      prompt: unbatched Prompt.
      depth_map: ``[H, W]`` metric depth of the same view.
      camera: unbatched Camera.
      depth_mode: see ``depth_at``.

    Returns:
      (Pose (world frame, numpy leaves), valid ``[4]`` (contact, z, y, M) bool, info dict with
      ``point_cam``, ``normal_cam``, ``depth``).
    """
    one = lambda tree: jax.tree_util.tree_map(lambda x: np.asarray(x)[None], tree)
    pose, valid, info = lift_prompts(one(prompt), np.asarray(depth_map)[None], one(camera),
                                     depth_mode=depth_mode)
    row = lambda tree: jax.tree_util.tree_map(lambda x: x[0], tree)
    return row(pose), valid[0], dict(point_cam=info["point_cam"][0], depth=float(info["depth"][0]),
                                     normal_cam=info["normal_cam"][0])
