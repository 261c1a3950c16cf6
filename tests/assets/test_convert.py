"""Converter on the hand-made fixture: MJCF contract, meshes, bad input, resumable runs."""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
import trimesh

from crayon_jax import convex
from crayon_jax.assets import convert, manifest, meshes, urdf

FAST = convert.ConvertConfig(hull=meshes.HullConfig(method="parts"))


@pytest.fixture
def converted(fixture_obj, tmp_path):
    rec = convert.convert_object(fixture_obj, tmp_path / "out", FAST)
    return rec, tmp_path / "out"


def test_fixture_converts(converted):
    rec, out = converted
    assert rec["status"] == "ok", rec["skip_reason"] or rec["stability"]
    assert rec["category"] == "FixtureCabinet"
    assert rec["xml_path"] == "fixture/object.xml"
    assert set(manifest.RECORD_FIELDS) <= set(rec)
    assert rec["mjx_cost"] is None
    on_disk = json.loads((out / "fixture" / "record.json").read_text())
    assert on_disk == json.loads(json.dumps(rec))
    assert not [p for p in out.iterdir() if p.name.startswith(".tmp_")]


def test_mjcf_contract(converted):
    rec, out = converted
    m = mujoco.MjModel.from_xml_path(str(out / rec["xml_path"]))
    bodies = {m.body(i).name for i in range(m.nbody)}
    assert {
        ln.name for ln in urdf.parse_urdf(out.parent / "ds/fixture/mobility.urdf").links
    } <= bodies
    assert m.body("base").parentid[0] == 0 and m.nq == 4  # no free joint
    expect = {
        "joint_door": (mujoco.mjtJoint.mjJNT_HINGE, (0, math.pi / 2)),
        "joint_drawer": (mujoco.mjtJoint.mjJNT_SLIDE, (0, 0.3)),
        "joint_knob_slide": (mujoco.mjtJoint.mjJNT_SLIDE, (-0.05, -0.01)),
        "joint_knob": (mujoco.mjtJoint.mjJNT_HINGE, (-math.pi, math.pi)),
    }
    for name, (jtype, rng) in expect.items():
        j = m.joint(name)
        assert j.type[0] == jtype
        np.testing.assert_allclose(j.range, rng, atol=1e-9)
        assert m.jnt_limited[j.id]
        assert m.dof_damping[j.dofadr[0]] == 10 and m.dof_frictionloss[j.dofadr[0]] == 4
        assert m.dof_armature[j.dofadr[0]] == pytest.approx(0.01)
    for g in range(m.ngeom):
        name = m.geom(g).name
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0
        assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
        assert m.geom_group[g] == (3 if "_hull" in name else 2), name
    hull_meshes = [m.geom_dataid[g] for g in range(m.ngeom) if "_hull" in m.geom(g).name]
    assert hull_meshes and max(m.mesh_vertnum[i] for i in hull_meshes) <= 64
    for b in range(1, m.nbody):
        assert m.body_mass[b] >= 0.05 - 1e-9
        assert (m.body_inertia[b] > 0).all()
    # textured door: a PNG texture made from the JPG, used by a material
    assert m.ntex == 1 and (out / "fixture/textures/tex0.png").is_file()
    door_geoms = [g for g in range(m.ngeom) if m.geom(g).name.startswith("link_door_vis")]
    assert m.mat_texid[m.geom_matid[door_geoms[0]]].max() == 0
    body_geom = m.geom("link_body_vis0")
    np.testing.assert_allclose(m.mat_rgba[body_geom.matid[0]], [0.2, 0.4, 0.8, 1.0])


def test_joint_world_axes_match_urdf(converted):
    rec, out = converted
    m = mujoco.MjModel.from_xml_path(str(out / rec["xml_path"]))
    d = mujoco.MjData(m)
    robot = urdf.parse_urdf(out.parent / "ds/fixture/mobility.urdf")
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = {
            n: rng.uniform(*m.joint(n).range)
            for n in ["joint_door", "joint_drawer", "joint_knob_slide", "joint_knob"]
        }
        for n, v in q.items():
            d.qpos[m.joint(n).qposadr[0]] = v
        mujoco.mj_kinematics(m, d)
        poses = urdf.link_world_poses(robot, q)
        for j in robot.movable_joints():
            t = poses[j.child]
            np.testing.assert_allclose(d.xaxis[m.joint(j.name).id], t[:3, :3] @ j.axis, atol=1e-9)
            if j.type != "prismatic":  # MuJoCo's slide anchor is the pre-translation point
                np.testing.assert_allclose(d.xanchor[m.joint(j.name).id], t[:3, 3], atol=1e-9)
        for ln, t in poses.items():
            np.testing.assert_allclose(d.xpos[m.body(ln).id], t[:3, 3], atol=1e-9)
    # manifest joint entries carry world axes at q = 0 and semantics
    door = next(j for j in rec["joints"] if j["name"] == "joint_door")
    np.testing.assert_allclose(door["axis_world"], [0, 0, -1], atol=1e-9)
    assert door["semantic"] == {"kind": "hinge", "label": "door"}
    drawer = next(j for j in rec["joints"] if j["name"] == "joint_drawer")
    np.testing.assert_allclose(drawer["axis_world"], [-1, 0, 0], atol=1e-9)  # front = -x


def test_stability_fixture(converted):
    rec, _ = converted
    st = rec["stability"]
    assert st["ok"] and st["settle"]["ok"]
    assert set(st["joints"]) == {"joint_door", "joint_drawer", "joint_knob_slide", "joint_knob"}
    for r in st["joints"].values():
        assert r["open_s"] is not None and r["close_s"] is not None


def test_bad_mesh_missing(fixture_obj, tmp_path):
    (fixture_obj / "textured_objs/door.obj").unlink()
    rec = convert.convert_object(fixture_obj, tmp_path / "out", FAST)
    assert rec["status"] == "skipped"
    assert "mesh file not found" in rec["skip_reason"] and "door.obj" in rec["skip_reason"]
    assert "link_door" in rec["skip_reason"]
    assert sorted(p.name for p in (tmp_path / "out/fixture").iterdir()) == ["record.json"]


def test_bad_malformed_urdf(fixture_obj, tmp_path):
    (fixture_obj / "mobility.urdf").write_text("<robot><link name='base'>")
    rec = convert.convert_object(fixture_obj, tmp_path / "out", FAST)
    assert rec["status"] == "skipped" and "malformed XML" in rec["skip_reason"]


def test_bad_joint_without_limits(fixture_obj, tmp_path):
    p = fixture_obj / "mobility.urdf"
    p.write_text(p.read_text().replace('<limit lower="0" upper="0.3"/>', ""))
    rec = convert.convert_object(fixture_obj, tmp_path / "out", FAST)
    assert rec["status"] == "skipped"
    assert "joint_drawer" in rec["skip_reason"] and "without <limit" in rec["skip_reason"]


def test_bad_zero_volume_mesh(fixture_obj, tmp_path):
    # every door face degenerate (collinear vertices): zero area and zero volume
    (fixture_obj / "textured_objs/door.obj").write_text(
        "v 0 0 0\nv 1 0 0\nv 2 0 0\nv 3 0 0\nf 1 2 3\nf 2 3 4\n"
    )
    rec = convert.convert_object(fixture_obj, tmp_path / "out", FAST)
    assert rec["status"] == "skipped"
    assert "zero" in rec["skip_reason"] and "link_door" in rec["skip_reason"]


def test_flat_mesh_is_thickened(fixture_obj, tmp_path):
    # a flat (zero-volume, positive-area) door is thickened to min_thickness, not skipped
    (fixture_obj / "textured_objs/door.obj").write_text(
        "v -0.4 -0.3 0.27\nv 0 -0.3 0.27\nv 0 0.3 0.27\nv -0.4 0.3 0.27\nf 1 2 3\nf 1 3 4\n"
    )
    rec = convert.convert_object(fixture_obj, tmp_path / "out", FAST)
    assert rec["status"] == "ok", rec["skip_reason"]
    assert rec["hulls_per_link"]["link_door"] == 1


def test_nonexistent_root(tmp_path):
    with pytest.raises(FileNotFoundError, match="dataset root not found"):
        convert.convert_dataset(tmp_path / "nope", tmp_path / "out", FAST, progress=False)
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "experiments.convert_assets",
            str(tmp_path / "nope"),
            "--out",
            str(tmp_path / "out"),
        ],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[2],
    )
    assert r.returncode == 2 and "dataset root not found" in r.stderr


def test_dataset_run_resumable_and_bad_object_isolated(tmp_path, make_obj):
    ds, out = tmp_path / "ds", tmp_path / "out"
    make_obj(ds, "good")
    bad = make_obj(ds, "bad")
    (bad / "mobility.urdf").write_text("not xml")
    (ds / "empty").mkdir()  # a folder without mobility.urdf is not an object
    man = convert.convert_dataset(ds, out, FAST, workers=2, progress=False)  # 2 processes
    assert man["counts"] == {"ok": 1, "unstable": 0, "skipped": 1}
    assert man["objects"]["bad"]["skip_reason"].startswith("URDFError")
    assert manifest.load_manifest(out) == json.loads((out / "manifest.json").read_text())
    stamp = (out / "good/record.json").stat().st_mtime_ns
    man2 = convert.convert_dataset(ds, out, FAST, workers=1, progress=False)
    assert (out / "good/record.json").stat().st_mtime_ns == stamp  # not redone
    assert man2["counts"] == man["counts"]
    convert.convert_dataset(ds, out, FAST, ids=["good"], force=True, progress=False)
    assert (out / "good/record.json").stat().st_mtime_ns != stamp


def test_load_manifest_rejects_bad(tmp_path):
    with pytest.raises(FileNotFoundError):
        manifest.load_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text(json.dumps({"schema_version": 99, "objects": {}}))
    with pytest.raises(ValueError, match="schema_version"):
        manifest.load_manifest(tmp_path)


def test_obj_reader_polygons_and_materials(tmp_path):
    (tmp_path / "a.mtl").write_text("newmtl red\nKd 1 0 0\nnewmtl blue\nKd 0 0 1\nd 0.5\n")
    (tmp_path / "a.obj").write_text(
        "mtllib a.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\n"
        "usemtl red\nf 1 2 3 4\nusemtl blue\nf -1 -4 -5\n"
    )
    parts = meshes.load_obj(tmp_path / "a.obj")
    assert [p.material.rgba for p in parts] == [(1.0, 0.0, 0.0, 1.0), (0.0, 0.0, 1.0, 0.5)]
    assert len(parts[0].faces) == 2 and len(parts[1].faces) == 1
    with pytest.raises(meshes.MeshError, match="not found"):
        meshes.load_obj(tmp_path / "missing.obj")
    (tmp_path / "b.obj").write_text("v 0 0\nf 1 2 3\n")
    with pytest.raises(meshes.MeshError, match="malformed OBJ"):
        meshes.load_obj(tmp_path / "b.obj")


def test_hull_vertex_cap_and_slivers():
    sphere = trimesh.creation.icosphere(subdivisions=3)  # 642 vertices
    capped = meshes.cap_vertices(sphere.convex_hull, 64)
    assert len(capped.vertices) <= 64 and capped.volume > 0.85 * sphere.volume
    big = trimesh.creation.box(extents=[1, 1, 1])
    sliver = trimesh.creation.box(extents=[1e-3, 1e-1, 1e-1])
    sliver.apply_translation([2, 0, 0])
    hulls = meshes.decompose([big, sliver], meshes.HullConfig(method="parts"))
    assert len(hulls) == 1  # 1e-5 of the largest volume: dropped


def test_hybrid_splits_concave_piece(tmp_path):
    # an open box (a "bucket"): one hull fills it; hybrid sends it to CoACD
    walls = [
        ([-0.5, -0.5, -0.5], [0.5, 0.5, -0.45]),
        ([-0.5, -0.5, -0.5], [-0.45, 0.5, 0.5]),
        ([0.45, -0.5, -0.5], [0.5, 0.5, 0.5]),
        ([-0.5, -0.5, -0.5], [0.5, -0.45, 0.5]),
        ([-0.5, 0.45, -0.5], [0.5, 0.5, 0.5]),
    ]
    bucket = trimesh.util.concatenate(
        [
            trimesh.creation.box(
                extents=np.subtract(h, lo),
                transform=trimesh.transformations.translation_matrix((np.add(lo, h)) / 2),
            )
            for lo, h in walls
        ]
    )
    pts = meshes.sample_surface(bucket.vertices, bucket.faces, 2000)
    parts = meshes.decompose([bucket], meshes.HullConfig(method="parts"))
    cfg = meshes.HullConfig(method="hybrid")
    hybrid, hit = meshes.decompose_cached([bucket], cfg, tmp_path / "cache")
    assert not hit and len(parts) == 1 and 2 <= len(hybrid) <= cfg.max_hulls
    assert all(len(h.vertices) <= 64 for h in hybrid)
    of_parts = np.percentile(meshes.overfill(parts, [bucket]), 95)
    of_hybrid = np.percentile(meshes.overfill(hybrid, [bucket]), 95)
    assert of_hybrid < 0.5 * of_parts
    assert np.percentile(meshes.distance_to_hulls(pts, hybrid), 99) < 0.03
    again, hit = meshes.decompose_cached([bucket], cfg, tmp_path / "cache")
    assert hit and len(again) == len(hybrid)
    # a new merge target reuses the cached CoACD split (one coacd_*.npz, no new one)
    fewer, hit = meshes.decompose_cached(
        [bucket], meshes.HullConfig(method="hybrid", max_hulls=2), tmp_path / "cache"
    )
    assert not hit and len(fewer) <= 2
    assert len(list((tmp_path / "cache").glob("coacd_*.npz"))) == 1


def test_update_record_hook(converted):
    rec, out = converted
    (out / "manifest.json").write_text(json.dumps(manifest.build_manifest(out, "ds", {})))
    manifest.update_record(out, "fixture", mjx_cost={"compile_s": 1.5})
    man = manifest.load_manifest(out)
    assert man["objects"]["fixture"]["mjx_cost"] == {"compile_s": 1.5}
    with pytest.raises(KeyError, match="unknown record fields"):
        manifest.update_record(out, "fixture", bogus=1)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "experiments.convert_assets", *map(str, args),
                           "--no-progress"], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[2])


def _one_error_line(r):
    lines = [x for x in r.stderr.splitlines() if "error: " in x]
    assert r.returncode == 2 and len(lines) == 1, (r.returncode, r.stderr)
    return lines[0]


def test_input_one_object_folder_instead_of_root(tmp_path, make_obj):
    obj = make_obj(tmp_path / "ds", "7001")
    out = tmp_path / "out"
    line = _one_error_line(_cli(obj, "--out", out))
    assert str(obj) in line and "not a dataset root" in line and "--ids 7001" in line
    assert not out.exists()  # no leftover record (nor folder)
    with pytest.raises(convert.InputError, match="one object"):
        convert.convert_dataset(obj, out, FAST, progress=False)
    assert not out.exists()


def test_input_missing_meta_json(tmp_path, make_obj):
    ds, out = tmp_path / "ds", tmp_path / "out"
    make_obj(ds, "good")
    (make_obj(ds, "nometa") / "meta.json").unlink()
    line = _one_error_line(_cli(ds, "--out", out))
    assert "object nometa" in line and "meta.json missing" in line and "category" in line
    assert not out.exists()
    (ds / "nometa" / "meta.json").write_text('{"model_id": "x"}')  # present, no category
    assert "no \"model_cat\"" in _one_error_line(_cli(ds, "--out", out))
    assert not out.exists()


def test_input_unknown_ids(tmp_path, make_obj):
    ds, out = tmp_path / "ds", tmp_path / "out"
    make_obj(ds, "7221")
    out.mkdir()
    line = _one_error_line(_cli(ds, "--out", out, "--ids", "7222"))
    assert "'7222' not found" in line and "did you mean '7221'" in line
    assert list(out.iterdir()) == []  # no record for the unknown id, no manifest
    with pytest.raises(convert.InputError, match="7222"):
        convert.convert_dataset(ds, out, FAST, ids=["7221", "7222"], progress=False)
    assert list(out.iterdir()) == []


def test_hull_defect_repaired_at_conversion(fixture_obj, tmp_path, monkeypatch):
    """A hull MJX would take as one face is repaired, with a warning naming link and hull."""
    real = convex.shape_defect
    calls = []

    def flat_first(points, *args, **kwargs):  # the first hull checked is reported defective
        calls.append(len(points))
        return "planar (forced)" if len(calls) == 1 else real(points, *args, **kwargs)

    monkeypatch.setattr(convert.convex, "shape_defect", flat_first)
    rec = convert.convert_object(fixture_obj, tmp_path / "out", FAST)
    assert rec["status"] == "ok", rec["skip_reason"]
    assert [w for w in rec["warnings"] if "hull 0: planar (forced)" in w], rec["warnings"]


def test_unrepairable_hull_names_object_link_hull(fixture_obj, tmp_path, monkeypatch):
    monkeypatch.setattr(convert.convex, "shape_defect", lambda *a, **k: "planar (forced)")
    rec = convert.convert_object(fixture_obj, tmp_path / "out", FAST)
    assert rec["status"] == "skipped"
    assert "object fixture link" in rec["skip_reason"] and "hull 0" in rec["skip_reason"]


def test_mjx_scene_check_runs_at_conversion(fixture_obj, tmp_path):
    from crayon_jax.sim.partnet import check_mjx

    rec = convert.convert_object(fixture_obj, tmp_path / "out", FAST, scene_check=check_mjx)
    assert rec["status"] == "ok", rec["stability"]
    mj = rec["stability"]["mjx"]
    assert mj["ok"] and set(mj["joints"]) == {j["name"] for j in rec["joints"]}
    assert all(r["n_pairs"] > 0 for r in mj["joints"].values())

    def failing(xml_path, record):
        return dict(ok=False, joints={"j": dict(ok=False, reason="hull 'h' rejected")})

    rec = convert.convert_object(fixture_obj, tmp_path / "out2", FAST, scene_check=failing)
    assert rec["status"] == "unstable" and not rec["stability"]["ok"]
    from crayon_jax.assets.stability import unstable_reason

    assert "mjx j: hull 'h' rejected" in unstable_reason(rec)


def test_exit_code_is_nonzero_when_nothing_converted(tmp_path, make_obj):
    """Every object skipped is not success: exit 1 naming them (it used to exit 0)."""
    ds, out = tmp_path / "ds", tmp_path / "out"
    obj = make_obj(ds, "7001")
    (obj / "mobility.urdf").write_text("<robot><link name='base'>")
    r = _cli(ds, "--out", out, "--method", "parts", "--no-stability")
    assert r.returncode == 1, r.stderr
    assert "1 of 1 objects did not convert" in r.stderr and "7001" in r.stderr


def test_interrupted_run_leaves_no_temp_folder(tmp_path, make_obj, monkeypatch):
    """Ctrl-C in the middle of a run: no ``.tmp_*`` folder stays in the output root, also
    one a killed worker left (here planted before the interrupt)."""
    ds, out = tmp_path / "ds", tmp_path / "out"
    make_obj(ds, "7001")
    make_obj(ds, "7002")

    def interrupt(bar, oid, rec):
        (out / ".tmp_7002_killed").mkdir()
        raise KeyboardInterrupt

    monkeypatch.setattr(convert, "_progress", interrupt)
    cfg = dataclasses.replace(FAST, check_stability=False)
    with pytest.raises(KeyboardInterrupt):
        convert.convert_dataset(ds, out, cfg, workers=1, progress=False)
    assert not list(out.glob(".tmp_*"))


def test_convert_command_starts_quietly(tmp_path, make_obj):
    """A converting run, MJX scene check on, prints no MJX "Failed to import warp" lines (its
    spawned workers import MJX afresh: the hull check and the scene check used to print them)."""
    ds, out = tmp_path / "ds", tmp_path / "out"
    make_obj(ds, "7001")
    r = _cli(ds, "--out", out, "--method", "parts")
    assert r.returncode == 0, r.stderr
    assert "warp" not in r.stdout + r.stderr, r.stdout + r.stderr
