"""Dataset tests render; the session dataset fixtures live in ``tests/conftest.py``."""

import os

import pytest


def pytest_collection_modifyitems(config, items):
    if os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"):
        skip = pytest.mark.skip(reason="dataset tests render: need libEGL (.ci/setup installs it)")
        for it in items:
            if ("tests/data/" in str(it.fspath) and "test_splits" not in str(it.fspath)
                    and "test_shards" not in str(it.fspath)):
                it.add_marker(skip)
