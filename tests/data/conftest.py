"""A debug dataset built once per test session (fixtures, native backend, CPU)."""

import os

import pytest

from crayon_jax.data.config import get_config
from crayon_jax.data.generate import generate


def pytest_collection_modifyitems(config, items):
    if os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"):
        skip = pytest.mark.skip(reason="dataset tests render: need libEGL (.ci/setup installs it)")
        for it in items:
            if "tests/data/" in str(it.fspath) and "test_splits" not in str(it.fspath):
                it.add_marker(skip)


@pytest.fixture(scope="session")
def debug_dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("data_debug")
    summary = generate(get_config("debug"), out, progress=False)
    return out, summary
