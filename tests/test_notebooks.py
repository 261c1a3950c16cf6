"""The notebooks: stored clean, and run top to bottom under a real Jupyter kernel."""

import json
import os
import shutil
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


# What a notebook finds in the runs folder that the suite's session fixtures already built
# (the same named configs, so the notebook's build call resumes them): (fixture, folder).
# In the default suite these are built anyway for tests/data, tests/eval and tests/model, so
# the notebooks do not build them twice (~50 s on 2 cores); their build code is tested there.
_SEEDS = {"03_prompts": ("debug_dataset", "data_debug"), "04_policy": ("debug_dataset",
          "data_debug"), "05_eval": ("debug_trialset", "nb05/trialset")}


@pytest.fixture(scope="module")
def module_runs(tmp_path_factory):
    """One ``CRAYON_JAX_RUNS`` for the module's notebooks, run in order as a user runs them
    (04 resumes 03's dataset)."""
    return tmp_path_factory.mktemp("nb_runs")


@pytest.fixture
def runs(module_runs, request):
    """``module_runs`` holding this notebook's ``_SEEDS`` entry (copied, at set-up)."""
    stem = request.node.callspec.params["nb"].stem
    if stem in _SEEDS:
        fixture, folder = _SEEDS[stem]
        if not (module_runs / folder).exists():
            shutil.copytree(request.getfixturevalue(fixture)[0], module_runs / folder)
    return module_runs


@pytest.mark.parametrize("nb", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs_under_a_kernel(nb, runs, tmp_path, monkeypatch):
    """Executed by nbclient in an IPython kernel, from a working folder that is neither the
    checkout nor beside ``shared/`` (notebooks used to find ``../shared`` and ``runs/`` from
    it); outputs go to ``CRAYON_JAX_RUNS`` (a fresh folder for the module); at least one
    picture is shown. The five took 242 s of calls on 2 CPU cores shared with other jobs
    (load ~5; 01 24 s, 02 87 s, 03 13 s, 04 73 s, 05 45 s), 03-05 reading seeded data."""
    nbclient = pytest.importorskip("nbclient")
    nbformat = pytest.importorskip("nbformat")
    if nb.stem.startswith("01") and not (ROOT.parent / "shared" / "partnet_mobility").is_dir():
        pytest.skip("needs ../shared/partnet_mobility")
    if os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"):
        pytest.skip("the notebooks render: needs libEGL (.ci/setup installs it)")
    work = tmp_path / "elsewhere"
    work.mkdir()
    monkeypatch.setenv("CRAYON_JAX_RUNS", str(runs))
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend shows figures
    book = nbformat.read(nb, as_version=4)
    nbclient.NotebookClient(book, timeout=900, kernel_name="python3",
                            resources={"metadata": {"path": str(work)}}).execute()
    images = [o for c in book.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if "image/png" in o.get("data", {})]
    assert images, f"{nb.name} showed no picture"
    if nb.stem == "04_policy":  # the tiny model memorised its 16 samples (64: test_overfit)
        text = "".join(o.get("text", "") for c in book.cells if c.cell_type == "code"
                       for o in c.get("outputs", []))
        assert "exact answers 1.00" in text, text[-2000:]
    assert not list(work.iterdir()), f"{nb.name} wrote into its working folder"
