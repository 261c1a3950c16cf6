"""The public API: each package's ``__all__`` names what users import, and each name resolves;
``import crayon_jax`` itself loads no heavy dependency (names load on first use)."""

import importlib
import subprocess
import sys

import pytest

PACKAGES = ("crayon_jax", "crayon_jax.assets", "crayon_jax.sim", "crayon_jax.prompts",
            "crayon_jax.model", "crayon_jax.data", "crayon_jax.train", "crayon_jax.eval")


@pytest.mark.parametrize("name", PACKAGES)
def test_every_public_name_resolves(name):
    pkg = importlib.import_module(name)
    assert pkg.__all__ and sorted(pkg.__all__) == dir(pkg) == pkg.__all__
    for public in pkg.__all__:
        assert getattr(pkg, public) is not None, f"{name}.{public}"
    with pytest.raises(AttributeError, match="did you mean"):
        getattr(pkg, pkg.__all__[0] + "x")


def test_import_crayon_jax_is_cheap():
    code = ("import sys, crayon_jax, crayon_jax.sim, crayon_jax.model; "
            "print(sorted(m for m in ('jax', 'mujoco', 'flax', 'trimesh') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
    from crayon_jax import Trial, sim  # a name and a subpackage, loaded on first use

    assert sim.make_rollout_fn.__module__ == "crayon_jax.sim.rollout"
    assert Trial.__module__ == "crayon_jax.types"
