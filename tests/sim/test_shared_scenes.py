"""Every shared object's every joint builds a scene under contact-pair budgets 0-8 on both
backends (issue 21 acceptance; slow: ~165 joints x 9 budgets, ~20 min on 2 CPU cores).

"Builds on both backends": ``object_scene`` succeeds; MJX's model of it is made
(``mjx_patch.put_model``, run by ``build_scene``) with no RuntimeWarning, and every paired hull
passes ``convex``'s checks (so MJX's preprocessing accepted it); the native model steps with
finite state. Needs the converted shared objects (``mjcf_assets/``); skipped without them.
"""

import warnings
from pathlib import Path

import mujoco
import numpy as np
import pytest

from crayon_jax import convex
from crayon_jax.sim import config, partnet

ASSETS = Path(__file__).resolve().parents[2] / "mjcf_assets"
BUDGETS = range(0, 9)


def _ids():
    return partnet.list_assets(ASSETS) if (ASSETS / "manifest.json").is_file() else []


@pytest.mark.slow
@pytest.mark.parametrize("oid", _ids() or ["none"])
def test_every_joint_builds_under_every_budget(oid):
    if oid == "none":
        pytest.skip(f"no converted shared objects under {ASSETS} (run crayon-convert)")
    asset = partnet.load_asset(ASSETS, oid)
    repairs = []
    for j in asset.joints:
        for b in BUDGETS:
            sim = config.SimConfig(max_link_hulls=b, max_parent_hulls=b)
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                sc = partnet.object_scene(asset, j["name"], sim=sim)
            bad = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
            assert not bad, (oid, j["name"], b, bad)
            m = sc.mj_model
            geoms = {int(g) for pair in zip(m.pair_geom1, m.pair_geom2, strict=True)
                     for g in pair if not sc.geom_is_hand[g]}
            for g in geoms:
                if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH:
                    mid = int(m.geom_dataid[g])
                    v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
                    bad = convex.shape_defect(v) or convex.mesh_defect(m, mid)
                    assert bad is None, (oid, j["name"], b, g, bad)
            d = mujoco.MjData(sc.native_model)
            for _ in range(5):
                mujoco.mj_step(sc.native_model, d)
            assert np.isfinite(d.qpos).all(), (oid, j["name"], b)
            repairs += [f"{j['name']}@{b}: {r}" for r in sc.hull_repairs]
    if repairs:
        print(f"\n{oid} hull repairs: {repairs}")
