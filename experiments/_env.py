"""Set-up and output helpers shared by the entry points (no crayon_jax imports)."""

import ctypes.util
import os
import pathlib


def setup_gl() -> None:
    """Picks an offscreen GL backend for MuJoCo's renderer unless MUJOCO_GL is set: EGL where
    libEGL is installed (GPU driver or Mesa), else OSMesa."""
    if "MUJOCO_GL" not in os.environ:
        os.environ["MUJOCO_GL"] = "egl" if ctypes.util.find_library("EGL") else "osmesa"


COMPILE_CACHE_ENV = "CRAYON_JAX_COMPILE_CACHE"
COMPILE_CACHE_MIN_ENV = "CRAYON_JAX_COMPILE_CACHE_MIN_S"


def enable_compile_cache(path: str | None = None, min_compile_s: float = 2.0) -> str | None:
    """Turns on JAX's persistent compilation cache for this process; returns its folder.

    A scene's batched trial compiles in ~25 s on a 2-core CPU and ~40 s on a GPU (BENCHMARKS.md);
    with the cache, a later process that builds the same program (same scene, batch size,
    preset, jax/XLA version, device and flags, which are all in the cache key) loads it
    instead: 7221's first call went from 23.4 to 7.7 s on the CPU, the rest being tracing.

    Args:
      path: cache folder; default ``$CRAYON_JAX_COMPILE_CACHE``, else
        ``~/.cache/crayon_jax/xla``. ``""``, ``"off"`` or ``"0"`` leave the cache off.
      min_compile_s: programs that compile faster than this are not stored;
        ``$CRAYON_JAX_COMPILE_CACHE_MIN_S`` overrides it (e.g. processes that load what
        another compiled, ``gpu_eval.sh sweep`` with ``STAGGER=1``).
    """
    from crayon_jax.fileio import cache_dir_setting

    if path is None:
        path = os.environ.get(COMPILE_CACHE_ENV)
    if path is None:
        path = str(pathlib.Path.home() / ".cache" / "crayon_jax" / "xla")
    path = cache_dir_setting(path)
    if path is None:
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", path)
    raw = os.environ.get(COMPILE_CACHE_MIN_ENV)
    if raw is not None:
        try:
            min_compile_s = float(raw)
        except ValueError:
            raise SystemExit(f"{COMPILE_CACHE_MIN_ENV}={raw!r} is not a number of seconds; "
                             "unset it or give one, e.g. 0.5") from None
    jax.config.update("jax_persistent_cache_min_compile_time_secs", min_compile_s)
    return path


def write_atomic(path: pathlib.Path, data: bytes) -> None:
    """Writes ``data`` to ``path`` via a temp file in the same folder and ``os.replace``, so a
    killed run never leaves a half-written file (creates the folder)."""
    from crayon_jax import fileio

    fileio.write_bytes(path, data)
