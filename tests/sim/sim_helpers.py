"""Shared compiled fixture scenes and helpers (each MJX compile costs ~30 s on 2 cores)."""

import dataclasses

import jax
import numpy as np
import pytest

from crayon_jax.sim import config, fixtures, rollout, samplers
from crayon_jax.sim.scene import Scene

N = 96  # one batch size for every MJX call of a scene, so each scene compiles once


@dataclasses.dataclass
class Compiled:
    fixture: fixtures.Fixture
    scene: Scene
    joint: str
    fn: object


def _compile(name, joint, suction=False, handles=True):
    fx = fixtures.make_fixture(name, handles=handles)
    sc = fx.make_scene(joint, scale=1.0, suction=suction)
    return Compiled(fx, sc, joint, rollout.make_rollout_fn(sc, config.get_preset("strict")))


@pytest.fixture(scope="session")
def grasp_scenes():
    return {
        "drawer": _compile("cabinet", "drawer_slide"),
        "door": _compile("cabinet", "door_hinge"),
        "lid": _compile("chest", "lid_hinge"),
    }


@pytest.fixture(scope="session")
def gt_results(grasp_scenes):
    """GT trials (N per scene, mixed pull/push) and their MJX outcomes."""
    out = {}
    for i, (k, c) in enumerate(grasp_scenes.items()):
        trials = samplers.batch(samplers.gt_trial, jax.random.PRNGKey(100 + i), N, c.scene,
                                c.fixture.handles[c.joint], task="mixed")
        out[k] = (trials, c.fn(trials))
    return out


def take(tree, idx):
    """First/selected rows of every leaf."""
    return jax.tree_util.tree_map(lambda x: x[np.asarray(idx)], tree)
