"""tests/ci_guard.py: on CI a missing GL backend is an error, and skips beyond the budget fail."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent


def _pytest(tmp_path, env_extra, body="def test_a():\n    pass\n", extra=()):
    (tmp_path / "test_x.py").write_text("import pytest\n\n" + body)
    env = {k: v for k, v in os.environ.items()
           if k not in ("CI", "CRAYON_SKIP_BUDGET", "PYTEST_ADDOPTS")}
    env.update(PYTHONPATH=str(HERE), **env_extra)
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "ci_guard",
                           "-p", "no:cacheprovider", *extra, str(tmp_path)], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=120)


def test_missing_gl_on_ci_is_an_error(tmp_path):
    r = _pytest(tmp_path, dict(CI="1", MUJOCO_GL="glfw"))
    assert r.returncode != 0 and "no offscreen GL" in r.stdout + r.stderr, r.stdout + r.stderr
    assert _pytest(tmp_path, dict(MUJOCO_GL="glfw")).returncode == 0  # not on CI: runs


# in one process, and in two xdist workers as .ci/run runs the suite (the skips reach the
# controller's report, which counts them)
@pytest.mark.parametrize("extra", [(), ("-n", "2")], ids=["one_process", "xdist_2"])
def test_skips_over_the_budget_fail_the_run(tmp_path, extra):
    body = "def test_a():\n    pass\n\n\ndef test_b():\n    pytest.skip('no data')\n"
    r = _pytest(tmp_path, dict(CRAYON_SKIP_BUDGET="0", MUJOCO_GL="egl"), body, extra)
    assert r.returncode == 1 and "over the skip budget of 0" in r.stdout, r.stdout
    assert "SKIPPED" in r.stdout  # -rs names it
    ok = _pytest(tmp_path, dict(CRAYON_SKIP_BUDGET="1", MUJOCO_GL="egl"), body, extra)
    assert ok.returncode == 0, ok.stdout
