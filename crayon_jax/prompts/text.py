"""Prompt + pose -> question and answer texts (numbers per PROTOCOL.md §6)."""

from __future__ import annotations

import numpy as np

from crayon_jax.prompts import templates
from crayon_jax.types import Camera, Pose, Prompt


def unit_dcol_drow(offset_rc) -> np.ndarray:
    """Unit 2D direction as (dcol, drow) from a (drow, dcol) pixel offset ``[..., 2]``."""
    v = np.asarray(offset_rc, np.float64)[..., ::-1]
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return np.where(n > 1e-12, v / np.maximum(n, 1e-12), 0.0)


def contact_pixel(prompt: Prompt) -> tuple[int, int]:
    """Integer contact pixel (row, col) of an unbatched prompt."""
    rc = np.floor(np.asarray(prompt.contact_px, np.float64)).astype(int)
    return int(rc[0]), int(rc[1])


def question_for(prompt: Prompt, level: str, task: str = "pull") -> str:
    """Question text for one (unbatched) prompt at a level; directions binned (dcol, drow)."""
    b = {name: templates.bin_value(unit_dcol_drow(getattr(prompt, f"{name}_px")))
         for name in ("up", "forward", "move")}
    return templates.question_text(level, contact_pixel(prompt), b["up"], b["forward"],
                                   b["move"], task=task)


def camera_directions(pose: Pose, camera: Camera) -> np.ndarray:
    """Unit camera-frame (OpenCV) directions ``[..., 3, 3]``: rows z (up), y (left), M."""
    dirs = np.stack([np.asarray(pose.up), np.asarray(pose.forward), np.asarray(pose.move_dir)],
                    axis=-2)
    rot = np.asarray(camera.world_from_cam)[..., :3, :3]
    cam = np.einsum("...ji,...kj->...ki", rot, dirs)  # R^T v for each of the 3 rows
    return cam / np.maximum(np.linalg.norm(cam, axis=-1, keepdims=True), 1e-12)


def answer_for(prompt: Prompt, pose: Pose, camera: Camera) -> str:
    """Ground-truth answer text for one pose: contact pixel and binned camera-frame z, y, M."""
    d = templates.bin_value(camera_directions(pose, camera))
    return templates.answer_text(contact_pixel(prompt), d[0], d[1], d[2])
