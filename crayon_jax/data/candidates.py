"""Ground-truth candidates from a rendered view (PROTOCOL.md §4), host numpy.

Contact pixels are drawn on the target link's visible mask, the 3D point comes from the metric
depth, the approach from the surface normal estimated on the depth map (so only observed
surface is used), y is random ⟂ z and M follows the joint kinematics.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from crayon_jax import geometry
from crayon_jax.sim.scene import Scene

VIEW_REASONS = ("ok", "empty_mask", "no_depth", "not_settled")
VIEW_REASON_ID = {n: i for i, n in enumerate(VIEW_REASONS)}
FAR_FRACTION = 0.99  # depth >= this fraction of the far plane = nothing hit


@dataclasses.dataclass(frozen=True)
class Candidates:
    """GT candidates of one view (world frame).

    Attributes:
      pixel ``[n, 2]`` int (row, col); contact, up, forward, move ``[n, 3]``.
    """

    pixel: np.ndarray
    contact: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    move: np.ndarray


def backproject(depth: np.ndarray, K: np.ndarray, world_from_cam: np.ndarray) -> np.ndarray:
    """World points ``[H, W, 3]`` of every pixel centre (``geometry.depth_points``)."""
    return geometry.depth_points(depth, K, world_from_cam)


def depth_normals(points: np.ndarray, mask: np.ndarray, eye: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Surface normals from back-projected points by central differences, facing the camera.

    Args:
      points: ``[H, W, 3]`` world points; mask ``[H, W]`` bool (the surface to use); eye ``[3]``.

    Returns:
      normals ``[H, W, 3]`` (unit, ``geometry.surface_normals``) and ``ok [H, W]``: the pixel
      and its 4 neighbours lie in the mask (so the differences stay on the same part).
    """
    ok = mask.copy()
    ok[1:-1, 1:-1] &= mask[:-2, 1:-1] & mask[2:, 1:-1] & mask[1:-1, :-2] & mask[1:-1, 2:]
    ok[[0, -1], :] = False
    ok[:, [0, -1]] = False
    n, nondegenerate = geometry.surface_normals(points, eye)
    return n, ok & nondegenerate


def move_directions(scene: Scene, object_qpos: np.ndarray, points: np.ndarray,
                    task_sign: float) -> np.ndarray:
    """Opening (x task sign) direction of points on the target link ``[n, 3]`` (host MuJoCo).

    Prismatic: the joint axis; revolute: the tangent axis x (point - anchor).
    """
    m = scene.mj_model
    d = mujoco.MjData(m)
    d.qpos[scene.obj_qadr] = object_qpos
    mujoco.mj_kinematics(m, d)
    jid = int(np.nonzero(m.jnt_qposadr == scene.target_qadr)[0][0])
    axis, anchor = d.xaxis[jid].copy(), d.xanchor[jid].copy()
    return geometry.move_direction(axis, anchor, points, scene.target_type == "slide", task_sign)


def view_candidates(rng: np.random.Generator, scene: Scene, object_qpos: np.ndarray,
                    depth: np.ndarray, seg: np.ndarray, K: np.ndarray,
                    world_from_cam: np.ndarray, n: int, task_sign: float,
                    approach_noise: float = 0.05, far: float | None = None
                    ) -> tuple[str, Candidates | None]:
    """Samples ``n`` GT candidates on the target link's visible mask.

    Args:
      rng: numpy Generator; scene: compiled scene; object_qpos ``[n_obj_q]`` (settled).
      depth ``[H, W]`` metric camera z; seg ``[H, W]`` body ids (-1 background).
      K ``[3, 3]``, world_from_cam ``[4, 4]``: the view's camera.
      n: candidates; task_sign: +1 pull / -1 push.
      far: depth of the far plane (pixels at >= 99% of it hit nothing).

    Returns:
      (view reason, candidates): ``empty_mask`` when the target link is not visible,
      ``no_depth`` when none of its pixels has a finite, hit depth; else ``ok``.
    """
    if not np.isin(seg, scene.target_bodies).any():
        return "empty_mask", None
    good = target_pixels(scene, depth, seg, far)
    if not good.any():
        return "no_depth", None
    pts, normals, ok = surface(depth, good, K, world_from_cam)
    pool = np.argwhere(ok if ok.any() else good)
    pick = pool[rng.choice(len(pool), size=n, replace=len(pool) < n)]
    return "ok", candidates_at(rng, scene, object_qpos, pts, normals, ok, pick, world_from_cam,
                               task_sign, approach_noise)


def target_pixels(scene: Scene, depth: np.ndarray, seg: np.ndarray, far: float | None = None
                  ) -> np.ndarray:
    """``[H, W]`` bool: pixels of the target link with a finite, hit depth."""
    far = float(scene.mj_model.vis.map.zfar * scene.mj_model.stat.extent) if far is None else far
    return (np.isin(seg, scene.target_bodies) & np.isfinite(depth) & (depth > 0)
            & (depth < FAR_FRACTION * far))


def surface(depth: np.ndarray, good: np.ndarray, K: np.ndarray, world_from_cam: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points ``[H, W, 3]``, normals ``[H, W, 3]`` and normal validity ``[H, W]`` of the
    ``good`` pixels of a depth map."""
    pts = backproject(np.where(good, depth, 0.0), K, world_from_cam)
    normals, ok = depth_normals(pts, good, world_from_cam[:3, 3])
    return pts, normals, ok


def candidates_at(rng: np.random.Generator, scene: Scene, object_qpos: np.ndarray,
                  pts: np.ndarray, normals: np.ndarray, ok: np.ndarray, pixels: np.ndarray,
                  world_from_cam: np.ndarray, task_sign: float, approach_noise: float = 0.05
                  ) -> Candidates:
    """GT candidates at given pixels ``[n, 2]`` (PROTOCOL.md §4): P from depth, z = -normal +
    U(-a, a)^3, y random ⟂ z, M from the joint kinematics. Pixels without a valid normal (a
    sliver of a part) approach along the view ray."""
    r, c = pixels[:, 0], pixels[:, 1]
    contact = pts[r, c]
    ray = world_from_cam[:3, 3] - contact
    ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
    nrm = np.where(ok[r, c][:, None], normals[r, c], ray)
    z = geometry.approach_axis(nrm, rng.uniform(-approach_noise, approach_noise, nrm.shape))
    y = geometry.perpendicular(rng.normal(size=z.shape), z)
    mv = move_directions(scene, object_qpos, contact, task_sign)
    return Candidates(pixel=pixels.astype(np.int32), contact=contact, up=z, forward=y, move=mv)
