"""Set-up and output helpers shared by the entry points (no crayon_jax imports)."""

import ctypes.util
import os
import pathlib
import tempfile


def setup_gl() -> None:
    """Picks an offscreen GL backend for MuJoCo's renderer unless MUJOCO_GL is set: EGL where
    libEGL is installed (GPU driver or Mesa), else OSMesa."""
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "egl" if ctypes.util.find_library("EGL") else "osmesa"


def write_atomic(path: pathlib.Path, data: bytes) -> None:
    """Writes ``data`` to ``path`` via a temp file in the same folder and ``os.replace``, so a
    killed run never leaves a half-written file (creates the folder)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".")
    with os.fdopen(fd, "wb") as f:
        f.write(data)
    os.replace(tmp, path)
