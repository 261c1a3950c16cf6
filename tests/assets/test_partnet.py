"""Real PartNet-Mobility objects from `../shared/partnet_mobility` (skipped if absent).

CI subset (`CI_IDS`, 10 objects from 8 categories) converted once per session with the shipped
default config into a tmp dir: joint types / world axes / limits match the URDF, link frames
match SAPIEN's (`sapien_link_poses.json`), the hull union covers the source collision surface
(bound below), hull caps hold, and the stability check passes.
`-m slow`: the joint and SAPIEN-frame checks on every shared object (converted with the fast
"parts" hulls, which do not change kinematics).

Surface bound (object at scale 1; PartNet objects are ~0.5-2 m): 99% of source collision-surface
samples lie within SURFACE_P99_M of the union of hulls, and every sample within
SURFACE_MAX_FRAC of the object's bounding-box diagonal.
"""

import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh
from partnet_ci import CI_IDS, PARTNET  # the session-wide CI subset (tests/conftest.py)

from crayon_jax.assets import convert, meshes, urdf

SURFACE_P99_M = 0.02
SURFACE_MAX_FRAC = 0.025

pytestmark = pytest.mark.skipif(
    not (PARTNET / "index.json").is_file(),
    reason=f"PartNet-Mobility data not found at {PARTNET} (shared dataset root)",
)


def _index():
    return {o["id"]: o for o in json.loads((PARTNET / "index.json").read_text())["objects"]}


@pytest.fixture(scope="session")
def all_converted(tmp_path_factory):
    out = tmp_path_factory.mktemp("partnet_all")
    cfg = convert.ConvertConfig(hull=meshes.HullConfig(method="parts"), check_stability=False)
    man = convert.convert_dataset(PARTNET, out, cfg, workers=1, progress=False)
    return out, man


def test_ci_subset_spans_categories():
    idx = _index()
    assert len(CI_IDS) >= 10 and len({idx[i]["category"] for i in CI_IDS}) >= 6


def check_joints_and_frames(out: Path, rec: dict, sapien: dict):
    """Compiled joints == URDF joints (type, world axis, limits); body frames == SAPIEN's."""
    robot = urdf.parse_urdf(PARTNET / rec["id"] / "mobility.urdf")
    m = mujoco.MjModel.from_xml_path(str(out / rec["xml_path"]))
    d = mujoco.MjData(m)
    movable = robot.movable_joints()
    mj_movable = [m.joint(j).name for j in range(m.njnt)]
    assert sorted(mj_movable) == sorted(j.name for j in movable)
    mujoco.mj_kinematics(m, d)
    poses = urdf.link_world_poses(robot)
    for j in movable:
        mj = m.joint(j.name)
        want = mujoco.mjtJoint.mjJNT_SLIDE if j.type == "prismatic" else mujoco.mjtJoint.mjJNT_HINGE
        assert mj.type[0] == want, j.name
        lo, hi = (-math.pi, math.pi) if j.type == "continuous" else (j.lower, j.upper)
        np.testing.assert_allclose(mj.range, [lo, hi], atol=1e-9, err_msg=j.name)
        world_axis = poses[j.child][:3, :3] @ np.array(j.axis)
        np.testing.assert_allclose(d.xaxis[mj.id], world_axis, atol=1e-6, err_msg=j.name)
    ref = sapien[rec["id"]]
    for sample in ref["samples"]:
        d.qpos[:] = 0
        for name, q in zip(ref["joints"], sample["qpos"], strict=True):
            d.qpos[m.joint(name).qposadr[0]] = q
        mujoco.mj_kinematics(m, d)
        for link, pose in sample["links"].items():
            b = m.body(link).id
            np.testing.assert_allclose(d.xpos[b], pose[:3], atol=1e-5, err_msg=link)
            assert abs(np.dot(d.xquat[b], pose[3:])) > 1 - 1e-6, link


@pytest.fixture(scope="session")
def sapien():
    return json.loads((PARTNET / "sapien_link_poses.json").read_text())


def test_ci_all_convert_and_are_stable(ci_converted):
    _, man = ci_converted
    assert set(man["objects"]) == set(CI_IDS)
    bad = {
        i: r["skip_reason"] or r["stability"]
        for i, r in man["objects"].items()
        if r["status"] != "ok"
    }
    assert not bad


@pytest.mark.parametrize("oid", CI_IDS)
def test_ci_joints_and_sapien_frames(ci_converted, sapien, oid):
    out, man = ci_converted
    check_joints_and_frames(out, man["objects"][oid], sapien)


@pytest.mark.parametrize("oid", CI_IDS)
def test_ci_hulls_cover_surface(ci_converted, oid):
    out, man = ci_converted
    rec = man["objects"][oid]
    robot = urdf.parse_urdf(PARTNET / oid / "mobility.urdf")
    m = mujoco.MjModel.from_xml_path(str(out / rec["xml_path"]))
    diag = float(np.linalg.norm(np.subtract(rec["bbox"]["max"], rec["bbox"]["min"])))
    dists = []
    for link in robot.links:
        pieces = meshes.link_collision_pieces(PARTNET / oid, link.collisions or link.visuals)
        if not pieces:
            continue
        hull_geoms = [g for g in range(m.ngeom) if m.geom(g).name.startswith(f"{link.name}_hull")]
        assert 1 <= len(hull_geoms) <= meshes.HullConfig().max_hulls
        hulls = []
        for g in hull_geoms:
            # read the hull back from the written file (link frame), as MuJoCo would
            mesh_file = out / oid / "meshes" / f"{m.geom(g).name}.obj"
            h = trimesh.load(mesh_file, force="mesh", process=False)
            assert len(h.vertices) <= 64
            hulls.append(trimesh.convex.convex_hull(h.vertices))
        src = trimesh.util.concatenate(pieces)
        n = int(np.clip(src.area * 4000, 500, 4000))
        pts = meshes.sample_surface(np.asarray(src.vertices), np.asarray(src.faces), n)
        dists.append(meshes.distance_to_hulls(pts, hulls))
    dist = np.concatenate(dists)
    assert np.percentile(dist, 99) <= SURFACE_P99_M, np.percentile(dist, [50, 90, 99, 100])
    assert dist.max() <= SURFACE_MAX_FRAC * diag, (dist.max(), diag)


@pytest.mark.slow
def test_all_objects_joints_and_frames(all_converted, sapien):
    out, man = all_converted
    assert set(man["objects"]) == set(_index())
    failures = {}
    for oid, rec in man["objects"].items():
        if rec["status"] == "skipped":
            failures[oid] = rec["skip_reason"]
            continue
        try:
            check_joints_and_frames(out, rec, sapien)
        except AssertionError as e:
            failures[oid] = str(e)[:300]
    assert not failures, failures
