"""The notebooks run top to bottom (code cells joined into one script, Agg backend; slow)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))


def _script(nb: Path) -> str:
    cells = json.loads(nb.read_text())["cells"]
    return "\n\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")


def test_notebooks_found_and_clean():
    assert len(NOTEBOOKS) >= 4
    for nb in NOTEBOOKS:  # stored without outputs, code compiles
        cells = json.loads(nb.read_text())["cells"]
        assert all(not c.get("outputs") for c in cells if c["cell_type"] == "code"), nb.name
        compile(_script(nb), nb.name, "exec")


@pytest.mark.slow
@pytest.mark.parametrize("nb", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(nb, tmp_path):
    shared = ROOT.parent / "shared"
    if nb.stem.startswith("01") and not (shared / "partnet_mobility").is_dir():
        pytest.skip("needs ../shared/partnet_mobility")
    # A fresh working folder laid out like a checkout (``runs/`` starts empty, ``../shared``
    # is the real one), so an earlier run's outputs cannot make the result.
    work = tmp_path / "repo"
    work.mkdir()
    if shared.is_dir():
        (tmp_path / "shared").symlink_to(shared)
    env = dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(ROOT))
    env.setdefault("MUJOCO_GL", "egl")
    r = subprocess.run([sys.executable, "-c", _script(nb)], cwd=work, env=env,
                       capture_output=True, text=True, timeout=1200)
    assert r.returncode == 0, f"{nb.name} failed:\n{r.stderr[-3000:]}"
