"""CI must not hide tests: pytest hooks that ``tests/conftest.py`` imports (a plugin module, so
a test can load it with ``-p ci_guard`` on its own files).

- With ``CI`` set, a missing offscreen GL backend (``MUJOCO_GL`` not egl/osmesa) stops the run
  at once: every rendering test would be skipped otherwise.
- With ``CRAYON_SKIP_BUDGET=N`` set (``.ci/run`` states it), more than N skipped tests fail
  the run (exit status 1), after the skip report (``-rs``).
"""

import os

import pytest


def pytest_sessionstart(session):
    if os.environ.get("CI") and os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"):
        raise pytest.UsageError(
            f"CI is set but MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: no offscreen GL "
            "backend, so every rendering test would be skipped; install libEGL (.ci/setup "
            "does) or unset CI to run without them")


@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session, exitstatus):
    budget = os.environ.get("CRAYON_SKIP_BUDGET")
    rep = session.config.pluginmanager.get_plugin("terminalreporter")
    if budget is None or rep is None:
        return
    skipped = len(rep.stats.get("skipped", []))
    if skipped > int(budget):
        rep.write_line(f"{skipped} tests skipped, over the skip budget of {budget} "
                       "(CRAYON_SKIP_BUDGET): failing the run", red=True)
        if session.exitstatus == 0:
            session.exitstatus = 1
