"""Test set-up: force JAX onto the CPU (CI has no accelerator) and import this checkout's
``crayon_jax`` (not another editable install, e.g. from a second worktree)."""

import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# JAX's persistent compile cache: the session gets its own empty folder (removed at exit), so
# nothing from outside the run is read, and a program one test compiled (an MJX trial on a
# fixture scene) is loaded by the next test instead of compiled again: in this process and in
# subprocesses (notebook kernels read JAX_COMPILATION_CACHE_DIR, entry points
# $CRAYON_JAX_COMPILE_CACHE). CRAYON_JAX_COMPILE_CACHE=off runs the suite without it.
if "CRAYON_JAX_COMPILE_CACHE" not in os.environ:
    import atexit
    import shutil
    import tempfile

    _XLA_CACHE = tempfile.mkdtemp(prefix="crayon_jax_test_xla_")
    atexit.register(shutil.rmtree, _XLA_CACHE, ignore_errors=True)
    os.environ["CRAYON_JAX_COMPILE_CACHE"] = _XLA_CACHE
# The contact-pair budget's plan cache (sim/hull_merge.py) is off: tests patch the hull rules
# (the cache key cannot see a monkeypatch) and must not read plans from outside the run; the
# cache's own test names a folder of its own.
os.environ.setdefault("CRAYON_JAX_HULL_CACHE", "off")
# Offscreen rendering on a CPU machine goes through EGL (Mesa) where it is installed.
if "MUJOCO_GL" not in os.environ:
    import ctypes.util

    if ctypes.util.find_library("EGL"):
        os.environ["MUJOCO_GL"] = "egl"

_ROOT = str(Path(__file__).resolve().parents[1])
if sys.path[0] != _ROOT:
    sys.path.insert(0, _ROOT)

from crayon_jax.fileio import cache_dir_setting  # noqa: E402  (numpy only: JAX not yet loaded)

if cache_dir_setting(os.environ["CRAYON_JAX_COMPILE_CACHE"]) is not None:
    os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.environ["CRAYON_JAX_COMPILE_CACHE"])

import pytest  # noqa: E402
from partnet_ci import CI_IDS, PARTNET  # noqa: E402

from crayon_jax.data.config import CONFIGS as DATA_CONFIGS  # noqa: E402


@pytest.fixture(scope="session")
def ci_converted(tmp_path_factory):
    """The CI subset converted once per session with the default config: (out_root, manifest)."""
    if not (PARTNET / "index.json").is_file():
        pytest.skip(f"PartNet-Mobility data not found at {PARTNET} (shared dataset root)")
    from crayon_jax.assets import convert

    out = tmp_path_factory.mktemp("partnet_ci")
    man = convert.convert_dataset(
        PARTNET, out, convert.ConvertConfig(), ids=CI_IDS, workers=2, progress=False
    )
    return out, man


def _can_render() -> bool:
    return os.environ.get("MUJOCO_GL") in ("egl", "osmesa")


@pytest.fixture(scope="session")
def debug_datasets(tmp_path_factory):
    """Factory ``make(**overrides) -> (root, summary)``: the ``debug`` data config with fields
    replaced, generated once per session per distinct override set (fixtures, native backend,
    CPU). Skips where nothing can render offscreen."""
    built = {}

    def make(**overrides):
        if not _can_render():
            pytest.skip("the debug dataset renders: needs libEGL (.ci/setup installs it)")
        key = tuple(sorted(overrides.items()))
        if key not in built:
            from crayon_jax.data.config import get_config
            from crayon_jax.data.generate import generate

            out = tmp_path_factory.mktemp("data_debug")
            built[key] = out, generate(get_config("debug", **overrides), out, progress=False)
        return built[key]

    return make


@pytest.fixture(scope="session")
def debug_dataset(debug_datasets):
    """The ``debug`` dataset as configured (3 jobs x 4 views x 8 candidates, ~16 samples)."""
    return debug_datasets()


# The debug64 data config as debug overrides (3 jobs x 12 views x 8 candidates, up to 4 kept
# per view: 74 samples, ~17 s on 2 CPU cores): the dataset `crayon-jax gen-data --config
# debug64` makes (tests/test_readme.py checks debug64 differs from debug only there).
DEBUG_64 = {k: getattr(DATA_CONFIGS["debug64"], k)
            for k in ("views_per_job", "candidates_per_view", "keep_per_view")}


@pytest.fixture(scope="session")
def debug_dataset_64(debug_datasets):
    """A ``debug`` variant with at least 64 samples (``DEBUG_64``), e.g. for overfitting."""
    out, summary = debug_datasets(**DEBUG_64)
    assert summary["samples"] >= 64, summary["samples"]
    return out, summary


@pytest.fixture(scope="session")
def debug_trialset(tmp_path_factory):
    """The ``debug`` eval trial set (fixtures, native), built once per session: (root, summary).
    Skips where nothing can render offscreen."""
    import os

    from crayon_jax.eval import trialset

    if os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"):
        pytest.skip("the trial set renders: needs libEGL (.ci/setup installs it)")
    out = tmp_path_factory.mktemp("ts_debug")
    summary = trialset.build(trialset.get_config("debug"), out, progress=False)
    return out, summary


# CI guards (missing EGL on CI is an error; a skip budget): tests/ci_guard.py.
from ci_guard import pytest_sessionfinish, pytest_sessionstart  # noqa: E402, F401
