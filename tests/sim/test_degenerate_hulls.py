"""Degenerate hulls (a planar cap, a sliver, a needle, too few points): detected, repaired or
fallen back from, reported, and the scenes built from them are accepted by MJX."""

import warnings

import mujoco
import numpy as np
import pytest
from synth_assets import BOX
from synth_assets import write_hinge_asset as _write_asset

from crayon_jax import convex
from crayon_jax.sim import config, hull_merge, partnet

_RING = np.linspace(0, 2 * np.pi, 24, endpoint=False)
# A flat cone 10 µm high: MuJoCo compiles it, MJX's preprocessing makes it ONE face.
CAP = np.concatenate([np.stack([0.1 * np.cos(_RING), 0.1 * np.sin(_RING), 0 * _RING], 1),
                      [[0, 0, 1e-5]]]) + [0.0, 0.25, 0.1]
# A 2 µm thick panel: MuJoCo and MJX take it, but a finger passes through it in one step.
SLIVER = np.array([[x, y, z] for x in (0, 0.3) for y in (0, 0.04) for z in (0, 2e-6)]) + [
    0.0, -0.3, 0.1]
# A rod 1 µm across.
_T = np.linspace(0, 0.3, 12)
NEEDLE = np.stack([_T, 1e-6 * np.cos(350 * _T), 1e-6 * np.sin(350 * _T)], 1) + [0.0, 0.0, 0.3]


def test_each_degenerate_set_is_detected_and_repaired():
    assert convex.points_defect(BOX) is None
    for pts, word in ((CAP, "planar"), (SLIVER, "planar"), (NEEDLE, "needle"),
                      (BOX[:3], "too few")):
        bad = convex.points_defect(pts)
        assert bad is not None and word in bad, bad
        fixed, note = convex.repair_points(pts)
        assert note is not None and word in note
        assert convex.points_defect(fixed) is None
        assert len(fixed) <= convex.MAX_VERTICES
        ext, _ = convex.principal_extents(fixed)
        assert ext[2] >= convex.MIN_THICKNESS * 0.999  # thickened to the stated 2 mm
        # the repaired hull stays within MIN_THICKNESS / 2 of the input points' hull
        dist = np.min(np.linalg.norm(fixed[:, None] - pts[None], axis=-1), axis=1)
        assert dist.max() <= np.sqrt(2) * convex.MIN_THICKNESS / 2 + 2 * convex.SNAP


def test_near_duplicate_vertices_zero_area_face_is_repaired():
    """A solid hull with vertices 1e-8 m apart: MJX's trimesh merges them and leaves a
    zero-area face (the 'invalid value encountered in divide' warning); snapping fixes it."""
    rng = np.random.default_rng(4)
    p = rng.normal(size=(20, 3))
    p = p / np.linalg.norm(p, axis=1, keepdims=True) * [0.3, 0.2, 0.1]
    pts = np.concatenate([p, p[:10] + rng.normal(size=(10, 3)) * 1e-8])
    assert "zero-area face" in convex.points_defect(pts)
    fixed, note = convex.repair_points(pts)
    assert "zero-area face" in note and "thickened" not in note  # solid: only snapped
    assert convex.points_defect(fixed) is None


def test_thin_but_solid_hull_is_left_alone():
    """The converter's thinnest hulls (2 mm thick) are not 'repaired'."""
    panel = BOX * [1, 1, 0.1]  # 2 mm thick
    assert convex.points_defect(panel) is None
    pts, note = convex.repair_points(panel)
    assert note is None


def _paired_meshes(scene):
    m = scene.mj_model
    geoms = {int(g) for a, b in zip(m.pair_geom1, m.pair_geom2, strict=True) for g in (a, b)
             if not scene.geom_is_hand[g]}
    return m, [int(m.geom_dataid[g]) for g in sorted(geoms) if m.geom_type[g] == 7]


@pytest.mark.parametrize("budget", [0, 1, 2, 3, 8])
def test_scene_of_degenerate_hulls_builds_and_mjx_accepts_it(tmp_path, budget):
    asset = _write_asset(tmp_path, dict(cap=CAP, sliver=SLIVER, needle=NEEDLE,
                                        door_box=BOX + [0, 0, 0.1]))
    assert "face(s)" in convex.points_defect(CAP, min_thickness=0)  # MJX alone: 1 face
    sim = config.SimConfig(max_link_hulls=budget, max_parent_hulls=budget)
    for suction in (False, True):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            sc = partnet.object_scene(asset, "hinge", sim=sim, suction=suction)
        assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], caught
        m, meshes = _paired_meshes(sc)
        assert meshes
        for mid in meshes:
            v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
            assert convex.mesh_defect(m, mid) is None
            assert convex.shape_defect(v) is None
        report = sc.pair_report()
        assert report["n_pairs"] == sc.n_pairs and report["hull_repairs"] == list(sc.hull_repairs)
        # each degenerate hull that stayed on its own is named in the report
        kept = {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_MESH, i) for i in meshes}
        for name in ("cap", "sliver", "needle"):
            if f"{name}_fixed" in kept:
                assert any(r.startswith(f"door/{name}:") for r in sc.hull_repairs)
            assert name not in kept  # never paired unrepaired
        if budget == 0:
            assert len(sc.hull_repairs) == 3, sc.hull_repairs
        # the native model steps (finite) with the hand resting in the scene
        d = mujoco.MjData(sc.native_model)
        for _ in range(20):
            mujoco.mj_step(sc.native_model, d)
        assert np.isfinite(d.qpos).all()


def test_merged_hull_that_cannot_be_repaired_falls_back(tmp_path, monkeypatch):
    asset = _write_asset(tmp_path, dict(a=BOX + [0, 0, 0.1], b=BOX + [0, 0, 0.13],
                                        c=BOX + [0, 0, 0.5]))
    real = convex.repair_points

    def fail_merged(points, *args, **kwargs):  # merged groups have > 8 input points
        if len(points) > len(BOX):
            raise convex.HullError("forced for the test")
        return real(points, *args, **kwargs)

    monkeypatch.setattr(hull_merge.convex, "repair_points", fail_merged)
    sc = partnet.object_scene(asset, "hinge", sim=config.SimConfig(max_link_hulls=1))
    assert sc.pair_hulls()["door"] == 3  # the budget of 1 fell back to the 3 members
    assert len(sc.hull_repairs) == 1
    assert "fell back to its 3 unmerged hulls" in sc.hull_repairs[0]
    assert "forced for the test" in sc.hull_repairs[0]


def test_unrepairable_hull_names_object_joint_and_hull(tmp_path, monkeypatch):
    asset = _write_asset(tmp_path, dict(cap=CAP, box=BOX + [0, 0, 0.1]))

    def never(points, *args, **kwargs):
        raise convex.HullError("no repair")

    monkeypatch.setattr(hull_merge.convex, "repair_points", never)
    with pytest.raises(partnet.SceneError, match=r"object deg .*joint 'hinge'.*hull 'cap'"):
        partnet.object_scene(asset, "hinge", sim=config.SimConfig(max_link_hulls=0))


def test_converter_mjx_check_names_object_joint_and_hull(tmp_path, monkeypatch):
    asset = _write_asset(tmp_path, dict(cap=CAP, box=BOX + [0, 0, 0.1]))
    res = partnet.check_mjx(asset.xml_path, asset.record)
    assert res["ok"], res
    assert any("door/cap" in r for r in res["joints"]["hinge"]["hull_repairs"])

    def never(points, *args, **kwargs):
        raise convex.HullError("no repair")

    monkeypatch.setattr(hull_merge.convex, "repair_points", never)
    res = partnet.check_mjx(asset.xml_path, asset.record)
    assert not res["ok"]
    reason = res["joints"]["hinge"]["reason"]
    assert "object deg" in reason and "'hinge'" in reason and "hull 'cap'" in reason
