"""The notebooks: stored clean, and run top to bottom under a real Jupyter kernel (slow)."""

import json
import os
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
        # paths come from the checkout, never from the working folder (issue 19)
        assert "'runs/" not in _script(nb) and "'../shared" not in _script(nb), nb.name


@pytest.mark.slow
@pytest.mark.parametrize("nb", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_under_a_kernel(nb, tmp_path, monkeypatch):
    """Executed by nbclient in an IPython kernel, from a working folder that is neither the
    checkout nor beside ``shared/`` (notebooks used to find ``../shared`` and ``runs/`` from
    it); outputs go to a fresh ``CRAYON_JAX_RUNS``; at least one picture is shown."""
    nbclient = pytest.importorskip("nbclient")
    nbformat = pytest.importorskip("nbformat")
    if nb.stem.startswith("01") and not (ROOT.parent / "shared" / "partnet_mobility").is_dir():
        pytest.skip("needs ../shared/partnet_mobility")
    if os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"):
        pytest.skip("the notebooks render: needs libEGL (.ci/setup installs it)")
    work = tmp_path / "elsewhere"
    work.mkdir()
    monkeypatch.setenv("CRAYON_JAX_RUNS", str(tmp_path / "runs"))
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend shows figures
    book = nbformat.read(nb, as_version=4)
    nbclient.NotebookClient(book, timeout=900, kernel_name="python3",
                            resources={"metadata": {"path": str(work)}}).execute()
    images = [o for c in book.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if "image/png" in o.get("data", {})]
    assert images, f"{nb.name} showed no picture"
    assert not list(work.iterdir()), f"{nb.name} wrote into its working folder"
