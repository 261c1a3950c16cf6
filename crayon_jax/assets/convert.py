"""Convert PartNet-Mobility objects to MJCF: one object (`convert_object`) or a dataset root
(`convert_dataset`, resumable, parallel processes, atomic per-object output).

Output: `<out_root>/<id>/{object.xml, meshes/, textures/, record.json}` and
`<out_root>/manifest.json` (schema in `crayon_jax.assets.manifest`). Skipped objects get a
folder holding only `record.json` with `status: "skipped"` and `skip_reason`.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import json
import multiprocessing
import shutil
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import mujoco
import numpy as np
import trimesh

from crayon_jax import convex, fileio
from crayon_jax.assets import manifest as _manifest
from crayon_jax.assets import meshes as _meshes
from crayon_jax.assets import mjcf as _mjcf
from crayon_jax.assets import stability as _stability
from crayon_jax.assets import urdf as _urdf
from crayon_jax.names import did_you_mean

# A scene check run on each converted object before it is installed (the stability check's
# "mjx" part): ``check(xml_path, record) -> {"ok": bool, ...}``. The converter knows nothing of
# the sim core (STYLE.md §5: assets/ imports numpy/trimesh/mujoco only), so the CLI passes
# ``crayon_jax.sim.partnet.check_mjx``; a module-level function, so spawned workers can run it.
SceneCheck = Callable[[Path, dict], dict]


class InputError(ValueError):
    """The converter's input is not what it needs; one line per problem, each naming the input
    and what to do. Raised before anything is written."""


@dataclasses.dataclass(frozen=True)
class ConvertConfig:
    """Everything that decides the converter's output.

    Attributes:
      hull: collision decomposition settings.
      mjcf: joint/inertia settings.
      stability: stability-check settings.
      check_stability: run the stability check (status "unstable" if it fails).
      cache_dir: decomposition cache folder (None: `<out_root>/.hull_cache`).
    """

    hull: _meshes.HullConfig = _meshes.HullConfig()
    mjcf: _mjcf.MjcfConfig = _mjcf.MjcfConfig()
    stability: _stability.StabilityConfig = _stability.StabilityConfig()
    check_stability: bool = True
    cache_dir: str | None = None

    def to_dict(self) -> dict:
        """Plain-JSON form (recorded in the manifest)."""
        return dataclasses.asdict(self)


def _write_record(folder: Path, rec: dict) -> None:
    _manifest.write_json_atomic(folder / "record.json", rec)


def _install(tmp: Path, dest: Path) -> None:
    """Move a finished temp folder to `dest`, replacing an old one (os.replace-based)."""
    if dest.exists():
        old = dest.with_name(f".old_{dest.name}_{time.time_ns()}")
        dest.replace(old)
        tmp.replace(dest)
        shutil.rmtree(old, ignore_errors=True)
    else:
        tmp.replace(dest)


def _subtree(robot: _urdf.Robot, link: str) -> list[str]:
    out, stack = [], [link]
    while stack:
        cur = stack.pop()
        out.append(cur)
        stack.extend(j.child for j in robot.children(cur))
    return out


def convert_object(obj_dir: str | Path, out_root: str | Path, cfg: ConvertConfig = ConvertConfig(),
                   scene_check: SceneCheck | None = None):
    """Convert one object folder; never raises for bad input (the record says why it skipped).

    Args:
      obj_dir: `<dataset_root>/<id>` with `mobility.urdf`, `textured_objs/`, `meta.json`,
        `semantics.txt`.
      out_root: output root; writes `<out_root>/<id>/` atomically (temp folder + os.replace).
      cfg: `ConvertConfig`.
      scene_check: run on the converted object when `cfg.check_stability` (see `SceneCheck`);
        its result is `record["stability"]["mjx"]` and a failure makes the object "unstable".
    Returns:
      the object's record (see `crayon_jax.assets.manifest`).
    """
    t0 = time.perf_counter()
    obj_dir, out_root = Path(obj_dir), Path(out_root)
    oid = obj_dir.name
    out_root.mkdir(parents=True, exist_ok=True)
    tmp = fileio.make_temp_dir(out_root, f".tmp_{oid}_")  # the user's mode, not 0700
    rec = _manifest.empty_record(oid)
    try:
        try:
            rec["category"] = _urdf.read_category(obj_dir / "meta.json")
            _convert_into(obj_dir, tmp, rec, cfg, out_root, scene_check)
        except Exception as e:  # noqa: BLE001 - every failure becomes a recorded skip reason
            rec["status"] = "skipped"
            rec["skip_reason"] = f"{type(e).__name__}: {e}"
            rec["xml_path"] = None
            for p in list(tmp.iterdir()):
                shutil.rmtree(p) if p.is_dir() else p.unlink()
            if not isinstance(e, (_urdf.URDFError, _meshes.MeshError, FileNotFoundError)):
                rec["warnings"].append(traceback.format_exc(limit=3))
        rec["conversion_time_s"] = round(time.perf_counter() - t0, 3)
        _write_record(tmp, rec)
        _install(tmp, out_root / oid)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)
    return rec


def _convert_into(obj_dir: Path, tmp: Path, rec: dict, cfg: ConvertConfig, out_root: Path,
                  scene_check: SceneCheck | None = None):
    oid = obj_dir.name
    if not obj_dir.is_dir():
        raise FileNotFoundError(f"object folder not found: {obj_dir}")
    robot = _urdf.parse_urdf(obj_dir / "mobility.urdf")
    semantics = _urdf.parse_semantics(obj_dir / "semantics.txt")
    cache = Path(cfg.cache_dir) if cfg.cache_dir else out_root / ".hull_cache"

    visuals, hulls, hits, n_dec = {}, {}, 0, 0
    for link in robot.links:
        try:
            vis = _meshes.link_visual_meshes(obj_dir, link.visuals)
            pieces = _meshes.link_collision_pieces(obj_dir, link.collisions or link.visuals)
        except _meshes.MeshError as e:
            raise _meshes.MeshError(f"object {oid} link {link.name!r}: {e}") from e
        # MuJoCo needs >= 4 vertices per mesh: a lone triangle of one material is dropped.
        visuals[link.name] = [vm for vm in vis if len(vm.vertices) >= 4]
        if len(visuals[link.name]) < len(vis):
            rec["warnings"].append(
                f"link {link.name}: dropped {len(vis) - len(visuals[link.name])} visual mesh(es) "
                "with < 4 vertices (MuJoCo minimum)"
            )
        hulls[link.name], hit = _meshes.decompose_cached(pieces, cfg.hull, cache)
        hits += hit
        n_dec += bool(pieces)
        if pieces and not hulls[link.name]:
            raise _meshes.MeshError(
                f"object {oid} link {link.name!r}: collision meshes have zero volume "
                "(no convex hull could be built)"
            )

    for j in robot.movable_joints():
        if not any(hulls[ln] for ln in _subtree(robot, j.child)):
            raise _meshes.MeshError(
                f"object {oid}: movable joint {j.name!r} moves no collision geometry "
                f"(link {j.child!r} and its children have no meshes)"
            )

    notes: list[str] = []
    xml_path = _mjcf.build_mjcf(robot, visuals, hulls, tmp, cfg.mjcf, model_name=f"partnet_{oid}",
                                notes=notes)
    defects = _hull_defects(xml_path)
    if defects:  # repair the hulls MJX would reject (as MuJoCo compiled them) and write again
        hulls = _repaired_hulls(oid, hulls, defects, cfg.hull, rec)
        xml_path = _mjcf.build_mjcf(robot, visuals, hulls, tmp, cfg.mjcf,
                                    model_name=f"partnet_{oid}")
        still = _hull_defects(xml_path)
        if still:
            (link, k), why = next(iter(still.items()))
            raise _meshes.MeshError(f"object {oid} link {link!r} hull {k}: {why} (after repair)")
    rec["warnings"] += notes
    try:
        model = mujoco.MjModel.from_xml_path(str(xml_path))
    except ValueError as e:
        raise _urdf.URDFError(f"object {oid}: MuJoCo could not compile the MJCF: {e}") from e

    mj_joints = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, k) for k in range(model.njnt)}
    if mj_joints != {j.name for j in robot.movable_joints()}:
        raise RuntimeError(f"object {oid}: compiled joints {sorted(mj_joints)} != URDF's movable")
    poses = _urdf.link_world_poses(robot)
    joints = []
    for j in robot.movable_joints():
        t = poses[j.child]
        kind, label = semantics.get(j.child, (None, None))
        joints.append(
            {
                "name": j.name,
                "type": j.type,
                "mj_type": "slide" if j.type == "prismatic" else "hinge",
                "axis": list(j.axis),
                "axis_world": [round(float(v), 9) for v in t[:3, :3] @ np.array(j.axis)],
                "anchor_world": [round(float(v), 9) for v in t[:3, 3]],
                "range": list(_mjcf.joint_range(j, cfg.mjcf)),
                "child_link": j.child,
                "parent_link": j.parent,
                "semantic": {"kind": kind, "label": label} if kind else None,
            }
        )

    pts = [(_mjcf_pts(vm.vertices, poses[ln])) for ln, vms in visuals.items() for vm in vms]
    if not pts:
        pts = [_mjcf_pts(np.asarray(h.vertices), poses[ln]) for ln, hs in hulls.items() for h in hs]
    allp = np.concatenate(pts)
    order = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in range(1, model.nbody)]
    hv = {ln: [len(h.vertices) for h in hs] for ln, hs in hulls.items() if hs}
    rec.update(
        status="ok",
        xml_path=f"{oid}/object.xml",
        joints=joints,
        links=order,
        hulls_per_link={ln: len(hs) for ln, hs in hulls.items() if hs},
        hull_vertices=hv,
        n_hulls=int(sum(len(hs) for hs in hulls.values())),
        max_hull_vertices=int(max((max(v) for v in hv.values()), default=0)),
        n_visual_geoms=int(sum(len(v) for v in visuals.values())),
        n_visual_faces=int(sum(len(vm.faces) for v in visuals.values() for vm in v)),
        n_textures=len(list((tmp / "textures").glob("*.png")))
        if (tmp / "textures").is_dir()
        else 0,
        bbox={"min": allp.min(0).round(6).tolist(), "max": allp.max(0).round(6).tolist()},
        hull_method=cfg.hull.method,
        decomposition_cache_hits=int(hits),
        decomposition_links=int(n_dec),
    )
    if cfg.check_stability:
        st = _stability.check_stability(model, cfg.stability)
        if scene_check is not None:
            st["mjx"] = scene_check(xml_path, dict(rec, id=oid))
            st["ok"] = st["ok"] and st["mjx"]["ok"]
        rec["stability"] = st
        if not st["ok"]:
            rec["status"] = "unstable"


def _hull_defects(xml_path: Path) -> dict[tuple[str, int], str]:
    """``{(link, k): why}`` for each collision hull ``<link>_hull<k>`` of the written MJCF that
    `convex` finds defective: its shape, or MJX's preprocessing of the hull MuJoCo compiles
    from the written file (hull geoms made collidable so that MuJoCo builds their hulls, as a
    scene that pairs them does)."""
    spec = mujoco.MjSpec.from_file(str(xml_path))
    names = [g.name for g in spec.geoms if g.group == 3 and "_hull" in g.name]
    for name in names:
        g = spec.geom(name)
        g.contype, g.conaffinity = 1, 1
    m = spec.compile()
    out = {}
    for name in names:
        gid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
        mid = int(m.geom_dataid[gid])
        v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
        bad = convex.shape_defect(v) or convex.mesh_defect(m, mid)
        if bad:
            link, k = name.rsplit("_hull", 1)
            out[(link, int(k))] = bad
    return out


def _repaired_hulls(oid: str, hulls: dict, defects: dict, cfg: _meshes.HullConfig, rec: dict
                    ) -> dict:
    """``hulls`` with each defective one replaced by `convex.repair_points` of its vertices
    (snap, thicken, re-hull), a warning recorded per hull.

    Raises:
      MeshError: a hull no repair saves; the message names object, link and hull.
    """
    hulls = {ln: list(hs) for ln, hs in hulls.items()}
    for (link, k), bad in defects.items():
        try:
            pts, note = convex.repair_points(np.asarray(hulls[link][k].vertices),
                                             cfg.min_thickness, cfg.max_hull_vertices)
        except convex.HullError as e:
            raise _meshes.MeshError(f"object {oid} link {link!r} hull {k}: {bad}; repair "
                                    f"failed: {e}") from e
        rec["warnings"].append(f"link {link} hull {k}: {bad}; {note or 're-hulled'}")
        hulls[link][k] = trimesh.convex.convex_hull(pts)
    return hulls


def _mjcf_pts(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    return np.asarray(v) @ t[:3, :3].T + t[:3, 3]


def list_objects(dataset_root: str | Path) -> list[str]:
    """Object ids under a dataset root: folders holding `mobility.urdf` plus `index.json` ids.

    Raises:
      FileNotFoundError: `dataset_root` is not a folder.
    """
    root = Path(dataset_root)
    if not root.is_dir():
        raise FileNotFoundError(
            f"dataset root not found: {root} (pass the folder that holds <id>/mobility.urdf)"
        )
    ids = {p.parent.name for p in root.glob("*/mobility.urdf")}
    index = root / "index.json"
    if index.is_file():
        try:
            ids |= {str(o["id"]) for o in json.loads(index.read_text()).get("objects", [])}
        except (json.JSONDecodeError, KeyError, TypeError, AttributeError):
            pass
    return sorted(ids, key=lambda s: (len(s), s))


def check_inputs(dataset_root: str | Path, ids: list[str] | None = None) -> list[str]:
    """What is wrong with a dataset root (and the requested ids), one line per problem.

    Checks: the root exists and is a dataset root (not one object's folder), holds objects,
    every requested id is one of them, and every object to convert has a readable
    `meta.json` with its category (`model_cat`).

    Returns:
      problems (empty: good to convert).
    """
    root = Path(dataset_root)
    if not root.is_dir():
        return [f"dataset root not found: {root} (pass the folder that holds "
                "<id>/mobility.urdf)"]
    if (root / "mobility.urdf").is_file():
        return [f"{root} is one object (it holds mobility.urdf), not a dataset root: pass its "
                f"parent folder, e.g. `crayon-convert {root.parent} --ids {root.name}`"]
    known = list_objects(root)
    if not known:
        return [f"no objects under {root}: expected <id>/mobility.urdf folders (is this the "
                "PartNet-Mobility root?)"]
    problems = []
    todo = known
    if ids is not None:
        unknown = [i for i in ids if i not in set(known)]
        for i in unknown:
            problems.append(f"object id {i!r} not found under {root} (no {root / i}/mobility.urdf"
                            f"){did_you_mean(i, known)} ({len(known)} objects there)")
        todo = [i for i in ids if i in set(known)]
    for i in todo:
        obj = root / i
        if not (obj / "mobility.urdf").is_file():
            problems.append(f"object {i}: {obj}/mobility.urdf missing (index.json lists it); "
                            "download the object again or drop it from --ids")
            continue
        meta = obj / "meta.json"
        if not meta.is_file():
            problems.append(f"object {i}: {meta} missing, so its category is unknown; add it "
                            '(PartNet-Mobility ships one: {"model_cat": "<Category>", ...})')
            continue
        try:
            cat = _urdf.read_category(meta)
        except _urdf.URDFError as e:
            problems.append(f"object {i}: {e}; fix or re-download meta.json")
            continue
        if not cat:
            problems.append(f'object {i}: {meta} has no "model_cat" (the category); add it')
    return problems


def _is_done(out_root: Path, oid: str, retry_skipped: bool) -> bool:
    rec_path = out_root / oid / "record.json"
    if not rec_path.is_file():
        return False
    try:
        rec = json.loads(rec_path.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return not (retry_skipped and rec.get("status") == "skipped")


def _worker(args):
    obj_dir, out_root, cfg, scene_check = args
    return convert_object(obj_dir, out_root, cfg, scene_check)


def convert_dataset(
    dataset_root: str | Path,
    out_root: str | Path,
    cfg: ConvertConfig = ConvertConfig(),
    *,
    ids: list[str] | None = None,
    workers: int = 1,
    force: bool = False,
    retry_skipped: bool = False,
    progress: bool = True,
    scene_check: SceneCheck | None = None,
) -> dict:
    """Convert every object of `dataset_root` into `out_root`; returns the manifest dict.

    Finished objects (a `record.json` exists) are not redone unless `force` (or
    `retry_skipped` for skipped ones). Objects run in `workers` spawned processes; a worker
    crash is recorded as that object's skip reason and the run goes on. `manifest.json` is
    rewritten atomically after every object. `scene_check`: see `convert_object`.

    Raises:
      FileNotFoundError: `dataset_root` does not exist.
      InputError: `check_inputs` found problems (nothing is written).
    """
    dataset_root, out_root = Path(dataset_root), Path(out_root)
    if not dataset_root.is_dir():
        raise FileNotFoundError(check_inputs(dataset_root)[0])
    problems = check_inputs(dataset_root, ids)
    if problems:
        raise InputError("\n".join(problems))
    all_ids = list_objects(dataset_root)
    if ids is not None:
        all_ids = [i for i in all_ids if i in set(ids)]
    out_root.mkdir(parents=True, exist_ok=True)
    todo = [i for i in all_ids if force or not _is_done(out_root, i, retry_skipped)]
    conf = cfg.to_dict()

    def refresh():
        man = _manifest.build_manifest(out_root, str(dataset_root), conf)
        _manifest.write_json_atomic(out_root / "manifest.json", man)
        return man

    bar = None
    if progress:
        from tqdm import tqdm  # lazy: only the CLI shows progress

        bar = tqdm(total=len(todo), desc="convert", unit="obj")
    try:
        _convert_all(list(todo), dataset_root, out_root, cfg, bar, refresh, workers,
                     scene_check)
    finally:
        # A worker killed mid-object (Ctrl-C reaches the whole process group; the pool may
        # terminate workers before their own clean-up runs) leaves its temp folder behind.
        for oid in todo:
            for tmp in out_root.glob(f".tmp_{oid}_*"):
                shutil.rmtree(tmp, ignore_errors=True)
        if bar is not None:
            bar.close()
    return refresh()


def _convert_all(pending, dataset_root, out_root, cfg, bar, refresh, workers, scene_check):
    """Converts ``pending`` in ``workers`` processes (see ``convert_dataset``)."""
    while pending:
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=max(1, workers), mp_context=ctx) as pool:
            futs = {pool.submit(_worker, (dataset_root / i, out_root, cfg, scene_check)): i
                    for i in pending}
            pending = []
            broken = False
            for fut in cf.as_completed(futs):
                oid = futs[fut]
                try:
                    rec = fut.result()
                except cf.process.BrokenProcessPool:
                    if not broken:  # the first failure is the crash culprit or a bystander
                        broken = True
                    pending.append(oid)
                    continue
                except Exception as e:  # noqa: BLE001
                    rec = _skip_record(out_root, oid, f"{type(e).__name__}: {e}")
                _progress(bar, oid, rec)
                refresh()
        if broken and pending:
            # Crashed pool: run the rest one at a time so the culprit is identified exactly.
            pending = _run_isolated(pending, dataset_root, out_root, cfg, bar, refresh,
                                    scene_check)


def _skip_record(out_root: Path, oid: str, reason: str, category: str = "") -> dict:
    """Writes and returns a ``skipped`` record for an object whose conversion failed."""
    rec = _manifest.empty_record(oid, category)
    rec["skip_reason"] = reason
    (out_root / oid).mkdir(exist_ok=True)
    _write_record(out_root / oid, rec)
    return rec


def _progress(bar, oid: str, rec: dict) -> None:
    if bar is not None:
        bar.update(1)
        bar.set_postfix_str(f"{oid}:{rec['status']}")


def _run_isolated(ids, dataset_root, out_root, cfg, bar, refresh, scene_check=None):
    """Convert `ids` one per fresh process; a native crash (CoACD aborts on a few PartNet
    meshes) is retried once with "parts" hulls, which use no CoACD, and recorded as a warning."""
    fallback = dataclasses.replace(cfg, hull=dataclasses.replace(cfg.hull, method="parts"))
    for oid in ids:
        rec = _run_one(dataset_root / oid, out_root, cfg, scene_check)
        if rec is None and cfg.hull.method != "parts":
            rec = _run_one(dataset_root / oid, out_root, fallback, scene_check)
            if rec is not None:
                rec["warnings"].append(
                    f"hull method {cfg.hull.method!r} crashed the worker (native code); "
                    "converted with 'parts' hulls instead"
                )
                _write_record(out_root / oid, rec)
        if rec is None:
            rec = _skip_record(out_root, oid,
                               "worker process crashed (native code) while converting",
                               category=_safe_category(dataset_root / oid))
        _progress(bar, oid, rec)
        refresh()
    return []


def _run_one(obj_dir: Path, out_root: Path, cfg: ConvertConfig,
             scene_check: SceneCheck | None = None) -> dict | None:
    """`convert_object` in a fresh process; None if that process crashed."""
    ctx = multiprocessing.get_context("spawn")
    with cf.ProcessPoolExecutor(max_workers=1, mp_context=ctx) as pool:
        try:
            return pool.submit(_worker, (obj_dir, out_root, cfg, scene_check)).result()
        except cf.process.BrokenProcessPool:
            return None


def _safe_category(obj_dir: Path) -> str:
    try:
        return _urdf.read_category(obj_dir / "meta.json")
    except Exception:  # noqa: BLE001 - only used to label a crash record
        return ""
