"""Pose -> 2D crayon prompt (pure jnp) and prompt -> crayon pixels (opencv, host)."""

from __future__ import annotations

import cv2
import jax.numpy as jnp
import numpy as np

from crayon_jax import constants, geometry
from crayon_jax.types import Camera, Pose, Prompt


def prompt_from_pose(pose: Pose, camera: Camera) -> Prompt:
    """The 2D prompt of a world-frame pose seen by a camera (PROTOCOL.md §6).

    Red: contact -> projection of P - 0.13 z; green: contact -> projection of P - 0.13 y;
    yellow: 10 px from the contact toward the projection of P + 0.13 M.

    Args:
      pose: world-frame Pose (leaves ``[..., 3]``).
      camera: Camera broadcastable to the pose's batch shape.

    Returns:
      Prompt with ``valid`` True where the contact is in front of the camera and inside the
      image and each stroke has non-zero length.
    """
    pc = geometry.world_to_cam(pose.contact, camera)
    K = camera.K
    length = constants.STROKE_LENGTH_M
    up = geometry.stroke_vector(pc, -geometry.dirs_world_to_cam(pose.up, camera), K, length)
    fwd = geometry.stroke_vector(pc, -geometry.dirs_world_to_cam(pose.forward, camera), K, length)
    mv = geometry.stroke_vector(pc, geometry.dirs_world_to_cam(pose.move_dir, camera), K, length)
    mv = constants.MOVE_STROKE_PX * geometry.normalize(mv)
    rc = geometry.project_cam(pc, K)
    inside = ((pc[..., 2] > 0) & (rc[..., 0] >= 0) & (rc[..., 0] < camera.height)
              & (rc[..., 1] >= 0) & (rc[..., 1] < camera.width))
    nonzero = [jnp.linalg.norm(v, axis=-1) > 1e-6 for v in (up, fwd, mv)]
    valid = jnp.stack([inside] + [inside & n for n in nonzero], axis=-1)
    return Prompt(contact_px=rc, up_px=up, forward_px=fwd, move_px=mv, valid=valid)


def draw_stroke(img: np.ndarray, start: np.ndarray, offset: np.ndarray, color, width: float
                 ) -> None:
    """A flat-ended line, like PIL's ``ImageDraw.line``, rasterised exactly.

    A pixel is painted iff its centre lies in the rectangle ``width`` wide around the segment
    ``start -> start + offset`` (continuous (row, col) coordinates, boundary included): an
    axis-aligned stroke is exactly ``width`` pixels wide and ends at the pixel containing its
    end point.
    """
    n = float(np.linalg.norm(offset))
    if n < 1e-9:
        return
    u = offset / n
    h, w = img.shape[:2]
    end = start + offset
    pad = width / 2.0 + 1.0
    r0 = max(int(np.floor(min(start[0], end[0]) - pad)), 0)
    r1 = min(int(np.ceil(max(start[0], end[0]) + pad)), h)
    c0 = max(int(np.floor(min(start[1], end[1]) - pad)), 0)
    c1 = min(int(np.ceil(max(start[1], end[1]) + pad)), w)
    if r0 >= r1 or c0 >= c1:
        return
    rr, cc = np.mgrid[r0:r1, c0:c1]
    dr, dc = rr + 0.5 - start[0], cc + 0.5 - start[1]
    along = dr * u[0] + dc * u[1]
    across = -dr * u[1] + dc * u[0]
    eps = 1e-9
    inside = (along >= -eps) & (along <= n + eps) & (np.abs(across) <= width / 2.0 + eps)
    img[r0:r1, c0:c1][inside] = color


def draw_prompt(rgb: np.ndarray, prompt: Prompt, level: str = "d") -> np.ndarray:
    """Draws the crayons of one prompt on a copy of an RGB image (no antialiasing).

    Order (PROTOCOL.md §6): blue contact disk (radius 3), red z stroke, green y stroke, yellow
    moving stroke; strokes are 5 px wide with flat ends. Elements with ``valid`` False are
    skipped.

    Args:
      rgb: ``[H, W, 3]`` uint8 image.
      prompt: unbatched Prompt (numpy or jax leaves).
      level: "a" (contact), "b" (+ z), "c" (+ y), "d" (+ moving direction).

    Returns:
      ``[H, W, 3]`` uint8 image with the crayons drawn.
    """
    if level not in constants.LEVEL_STROKES:
        raise ValueError(f"unknown prompt level {level!r}; expected one of a, b, c, d")
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[-1] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"draw_prompt needs an [H, W, 3] uint8 image, got {rgb.shape} "
                         f"{rgb.dtype}")
    img = np.ascontiguousarray(rgb.copy())
    valid = np.asarray(prompt.valid, bool)
    c = np.asarray(prompt.contact_px, np.float64)
    if c.shape != (2,):
        raise ValueError(f"draw_prompt draws one prompt; contact_px has shape {c.shape}")
    elements = constants.LEVEL_STROKES[level]
    if valid[0]:
        center = (int(np.floor(c[1])), int(np.floor(c[0])))
        cv2.circle(img, center, constants.DOT_RADIUS_PX, constants.COLORS["contact"], -1,
                   lineType=cv2.LINE_8)
    for i, name in enumerate(constants.STROKES, start=1):
        if name in elements and valid[i]:
            off = np.asarray(getattr(prompt, f"{name}_px"), np.float64)
            draw_stroke(img, c, off, constants.COLORS[name], constants.STROKE_WIDTH_PX)
    return img
