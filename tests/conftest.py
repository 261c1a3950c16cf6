"""Test set-up: force JAX onto the CPU (CI has no accelerator) and import this checkout's
``crayon_jax`` (not another editable install, e.g. from a second worktree)."""

import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# Offscreen rendering on a CPU machine goes through EGL (Mesa) where it is installed.
if "MUJOCO_GL" not in os.environ:
    import ctypes.util

    if ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"

_ROOT = str(Path(__file__).resolve().parents[1])
if sys.path[0] != _ROOT:
    sys.path.insert(0, _ROOT)

import pytest  # noqa: E402
from partnet_ci import CI_IDS, PARTNET  # noqa: E402


@pytest.fixture(scope="session")
def ci_converted(tmp_path_factory):
    """The CI subset converted once per session with the default config: (out_root, manifest)."""
    if not (PARTNET / "index.json").is_file():
        pytest.skip(f"PartNet-Mobility data not found at {PARTNET} (shared dataset root)")
    from crayon_jax.assets import convert

    out = tmp_path_factory.mktemp("partnet_ci")
    man = convert.convert_dataset(
        PARTNET, out, convert.ConvertConfig(), ids=CI_IDS, workers=1, progress=False
    )
    return out, man
