"""Contact-pair budget: hull merging (hand-worked cubes) and budgeted scenes of real objects."""

import dataclasses

import mujoco
import numpy as np
import pytest
import trimesh

from crayon_jax.sim import config, hull_merge, partnet


def _cube(lo, size=1.0):
    return np.array(np.meshgrid(*[[0.0, size]] * 3)).reshape(3, -1).T + np.asarray(lo)


def test_merge_groups_hand_worked():
    # cubes 0 and 1 touch (their union's hull adds no volume); 2 is far; 3 overlaps 2
    hulls = [_cube([0, 0, 0]), _cube([1, 0, 0]), _cube([5, 5, 5]), _cube([5.5, 5, 5])]
    assert hull_merge.merge_groups(hulls, 4) == [[0], [1], [2], [3]]
    assert hull_merge.merge_groups(hulls, 2) == [[0, 1], [2, 3]]
    assert hull_merge.merge_groups(hulls, 1) == [[0, 1, 2, 3]]
    with pytest.raises(ValueError, match="cap"):
        hull_merge.merge_groups(hulls, 0)


def test_hull_points_caps_vertices_inside_hull():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(2000, 3))
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)  # all on the hull: 2000 hull vertices
    v = hull_merge.hull_points(pts, 64)
    assert 4 <= len(v) <= 64
    assert np.all(np.linalg.norm(v, axis=1) <= 1 + 1e-9)  # a subset of the sphere's points
    # axis extremes are kept, so the capped hull spans the full extent
    np.testing.assert_allclose(v.max(0), pts.max(0))
    np.testing.assert_allclose(v.min(0), pts.min(0))


def _spec_with_cubes(n):
    spec = mujoco.MjSpec()
    body = spec.worldbody.add_body(name="link")
    for i in range(n):
        spec.add_mesh(name=f"m{i}", uservert=_cube([i, 0, 0]).ravel().tolist())
        body.add_geom(name=f"g{i}", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"m{i}",
                      group=3, contype=0, conaffinity=0, density=0.0)
    return spec


def test_merge_link_hulls_replaces_geoms_in_place():
    spec = _spec_with_cubes(4)
    names = tuple(f"g{i}" for i in range(4))
    assert hull_merge.merge_link_hulls(spec, names, 0).geoms == names  # 0 = no budget
    assert hull_merge.merge_link_hulls(spec, names, 4).geoms == names
    new = hull_merge.merge_link_hulls(spec, names, 2, "b")
    # ties (every adjacent pair adds no volume) go to the first pair: {0, 1, 2} and {3}
    assert new.geoms == ("link_b0", "g3")
    assert new.repairs == ()  # cubes: nothing to repair
    m = spec.compile()
    assert m.ngeom == 2 and set(m.geom_group) == {3}
    # the merged hulls are the boxes [0,3] and [3,4] along x: total volume 4
    vol = 0.0
    for g in range(m.ngeom):
        mid = m.geom_dataid[g]
        v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        vol += trimesh.convex.convex_hull(v).volume
    assert vol == pytest.approx(4.0, rel=1e-6)


def test_budgeted_scene_of_converted_object(ci_converted):
    """7221 (8 + 8 hulls): 32 pairs in full, 3 x 2 + 2 = 8 under the 2:2 budget; the merged
    hulls still cover the link's original hull vertices (each within 1.5 cm of some merged hull's
    half-spaces; only the 64-vertex cap leaves vertices outside: 1.2 cm measured)."""
    root, _ = ci_converted
    asset = partnet.load_asset(root, "7221")
    joint = asset.joints[0]["name"]
    sim = config.SimConfig()
    full = partnet.object_scene(asset, joint, sim=dataclasses.replace(
        sim, max_link_hulls=0, max_parent_hulls=0))
    small = partnet.object_scene(asset, joint, sim=dataclasses.replace(
        sim, max_link_hulls=2, max_parent_hulls=2))
    assert (full.n_pairs, small.n_pairs) == (32, 8)
    assert full.pair_hulls() == {"link_0": 8, "link_1": 8}
    assert small.pair_hulls() == {"link_0": 2, "link_1": 2}

    def target_hulls(sc):
        m, out = sc.mj_model, []
        d = mujoco.MjData(m)
        mujoco.mj_kinematics(m, d)
        for g in range(m.ngeom):
            if m.geom_bodyid[g] in sc.target_bodies and m.geom_group[g] == 3:
                mid = m.geom_dataid[g]
                v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
                out.append(v @ d.geom_xmat[g].reshape(3, 3).T + d.geom_xpos[g])
        return out

    src, merged = target_hulls(full), target_hulls(small)
    assert len(src) == 8 and len(merged) == 2
    pts = np.concatenate(src)


    def violation(h, p):  # largest half-space violation of p by convex hull h (0 inside)
        hull = trimesh.convex.convex_hull(h)
        off = np.sum(hull.face_normals * hull.triangles[:, 0], axis=1)
        return np.maximum((p @ hull.face_normals.T - off).max(axis=1), 0.0)

    outside = np.min([violation(h, pts) for h in merged], axis=0)
    assert outside.max() < 0.015, outside.max()


def _mjb(m: mujoco.MjModel) -> bytes:
    buf = np.zeros(mujoco.mj_sizeModel(m), np.uint8)
    mujoco.mj_saveModel(m, None, buf)
    return buf.tobytes()


def test_plan_cache_gives_the_same_scene_and_is_keyed_by_its_settings(ci_converted, tmp_path,
                                                                      monkeypatch):
    """The budgeted scene of 7221 built with the plan cache off, then cold (writes), then warm
    (reads): the same compiled models (MJB bytes) and repairs; another cap is another key; a
    corrupt cache file is worked out again."""
    root, _ = ci_converted
    asset = partnet.load_asset(root, "7221")
    joint = asset.joints[0]["name"]

    def build(cache, cap=2):
        monkeypatch.setenv(hull_merge.HULL_CACHE_ENV, cache)
        sim = dataclasses.replace(config.SimConfig(), max_link_hulls=cap, max_parent_hulls=2)
        sc = partnet.object_scene(asset, joint, sim=sim)
        return _mjb(sc.mj_model), _mjb(sc.native_model), sc.hull_repairs, sc.pair_hulls()

    folder = tmp_path / "plans"
    off = build("off")
    assert not folder.exists()
    cold = build(str(folder))
    files = sorted(folder.glob("*.json"))
    assert len(files) == 2  # the link's plan and the parent's
    warm = build(str(folder))
    assert off == cold == warm
    assert sorted(folder.glob("*.json")) == files  # read, not written again
    one = build(str(folder), cap=1)
    assert one[3] == {"link_0": 1, "link_1": 2} and len(list(folder.glob("*.json"))) == 3
    for f in files:
        f.write_text("{not json")
    assert build(str(folder)) == off
