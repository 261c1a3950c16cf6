"""Process set-up shared by the entry points (environment only; no crayon_jax imports)."""

import ctypes.util
import os


def setup_gl() -> None:
    """Picks an offscreen GL backend for MuJoCo's renderer unless MUJOCO_GL is set: EGL where
    libEGL is installed (GPU driver or Mesa), else OSMesa."""
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "egl" if ctypes.util.find_library("EGL") else "osmesa"
