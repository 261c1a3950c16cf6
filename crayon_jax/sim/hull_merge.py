"""Contact-pair budget of an object scene: merge a link's collision hulls down to a cap.

MJX evaluates every contact pair at every step (no broad phase), so its trial throughput falls
roughly in proportion to the pair count (``reference/mjx_probe.md``: the crossover with 16
native cores is ~12 pairs). A converted link has up to 8 hulls; paired with the three hand
proxies that is 24 pairs for the target link alone. ``merge_link_hulls`` replaces the hulls of
each listed body by at most ``cap`` convex hulls, agglomerating greedily the two hulls whose
merged convex hull adds the least volume (pieces of one panel first, a handle last). Merged
hulls are capped at 64 vertices (farthest-point subset of the merged hull, re-hulled), so they
lie inside the exact merged hull.

Every hull it returns passes ``convex.points_defect`` (MJX's own preprocessing included): a
defective hull (planar, collinear, a zero-area face, too few points) is repaired by
``convex.repair_points`` (snap, thicken, re-hull); a merged hull that cannot be repaired falls
back to its unmerged members. Each repair and fallback is one line of ``BudgetedHulls.repairs``,
which the scene keeps (``Scene.hull_repairs``, ``Scene.pair_report``).

Both backends simulate the budgeted scene, so native and MJX run the same geometry; the
budget is a scene property (``Scene.n_pairs``; ``SimConfig.max_link_hulls`` /
``max_parent_hulls``).

The budget is the same for every scene of one object and joint, and working it out (hull
volumes, MJX's preprocessing of every candidate) is most of a scene's build (~1 s on a 2-core
CPU). So its result, the plan of which hulls replace which, is cached on disk, one JSON file a
key, in ``$CRAYON_JAX_CACHE/hull_budget/`` (``CRAYON_JAX_HULL_CACHE`` names another folder,
``off`` turns it off). The key covers everything the plan reads: the listed geoms' names,
bodies, types, poses and mesh vertices and faces as MuJoCo compiled them, the cap and tag, the
mujoco, MJX and trimesh versions and the source of this module and ``convex`` (which holds the
rules and the hull settings). A plan read back is applied exactly as a fresh one (the same spec
edits in the same order).
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import os
import pathlib

import mujoco
import numpy as np
import trimesh

from crayon_jax import convex, fileio

MAX_HULL_VERTICES = convex.MAX_VERTICES
HULL_CACHE_ENV = "CRAYON_JAX_HULL_CACHE"
hull_points = convex.hull_points  # the one capped-hull routine (re-exported for callers)


def _volume(points: np.ndarray) -> float:
    try:
        return float(trimesh.convex.convex_hull(points, qhull_options="QbB Pp QJ").volume)
    except Exception:  # degenerate (flat) sets have no volume
        return 0.0


def merge_groups(hulls: list[np.ndarray], cap: int) -> list[list[int]]:
    """Greedy agglomeration of hulls (vertex sets) into at most ``cap`` groups.

    Each round merges the two groups whose union's convex hull exceeds the sum of their
    volumes by the least.

    Args:
      hulls: per hull its vertices ``[V_i, 3]``; cap: groups wanted (>= 1).

    Returns:
      groups of hull indices (each sorted), ordered by their first member.
    """
    if cap < 1:
        raise ValueError(f"hull cap must be >= 1, got {cap}")
    groups = [[i] for i in range(len(hulls))]
    pts = [np.asarray(h, dtype=np.float64) for h in hulls]
    vol = [_volume(p) for p in pts]
    # the volume of each pair's union, kept across rounds: a group's members fix its points
    # (and two groups keep their order in the list), so a pair untouched by a merge has the
    # same union as in the round before
    union: dict[tuple[tuple[int, ...], tuple[int, ...]], float] = {}

    def union_volume(a: int, b: int) -> float:
        key = (tuple(groups[a]), tuple(groups[b]))
        if key not in union:
            union[key] = _volume(np.concatenate([pts[a], pts[b]]))
        return union[key]

    while len(groups) > cap:
        best, pair = np.inf, (0, 1)
        for a in range(len(groups)):
            for b in range(a + 1, len(groups)):
                grow = union_volume(a, b) - vol[a] - vol[b]
                if grow < best:
                    best, pair = grow, (a, b)
        a, b = pair
        merged = union_volume(a, b)
        groups[a] = sorted(groups[a] + groups[b])
        pts[a] = np.concatenate([pts[a], pts[b]])
        vol[a] = merged
        del groups[b], pts[b], vol[b]
    order = np.argsort([g[0] for g in groups])
    return [groups[i] for i in order]


def _body_frame_vertices(m: mujoco.MjModel, geom_id: int) -> np.ndarray:
    mid = m.geom_dataid[geom_id]
    v = m.mesh_vert[m.mesh_vertadr[mid]:m.mesh_vertadr[mid] + m.mesh_vertnum[mid]]
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.geom_quat[geom_id])
    return v.astype(np.float64) @ rot.reshape(3, 3).T + m.geom_pos[geom_id]


@dataclasses.dataclass(frozen=True)
class BudgetedHulls:
    """What ``merge_link_hulls`` left in the spec.

    Attributes:
      geoms: the geom names that replace the listed geoms (unchanged names where nothing was
        merged or repaired).
      repairs: one line per repaired hull or fallen-back merge, ``"<body>/<hull>: <what>"``.
    """

    geoms: tuple[str, ...]
    repairs: tuple[str, ...] = ()


def _add_hull(spec: mujoco.MjSpec, like: mujoco.MjsGeom, name: str, pts: np.ndarray) -> str:
    """Adds mesh + geom ``name`` (body-frame vertices ``pts``) with ``like``'s contact flags."""
    spec.add_mesh(name=name, uservert=pts.astype(np.float32).ravel().tolist(),
                  maxhullvert=MAX_HULL_VERTICES)
    like.parent.add_geom(
        name=name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=name, group=like.group,
        contype=like.contype, conaffinity=like.conaffinity, friction=like.friction,
        rgba=like.rgba, density=0.0)
    return name


def _compile_collidable(spec: mujoco.MjSpec, geoms: tuple[str, ...]) -> mujoco.MjModel:
    """``spec`` compiled with ``geoms`` collidable, so MuJoCo builds their hulls as the scene
    (which pairs them) will: ``convex.mesh_defect`` then sees exactly what MJX will."""
    c = spec.copy()
    for name in geoms:
        g = c.geom(name)
        g.contype, g.conaffinity = 1, 1
    return c.compile()


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return ""


@functools.cache
def _code_hash() -> str:
    """Hash of the source of this module and ``convex``: a changed rule, setting (hull
    vertices, thickness, snap) or plan format is a new key."""
    h = hashlib.sha256()
    for f in (__file__, convex.__file__):
        h.update(pathlib.Path(f).read_bytes())
    return h.hexdigest()


def _plan_key(m: mujoco.MjModel, by_body: dict[str, list[str]], cap: int, tag: str) -> str:
    """Hash of everything ``_make_plan`` reads (module doc)."""
    h = hashlib.sha256(json.dumps({
        "code": _code_hash(), "cap": cap, "tag": tag, "bodies": by_body,
        "mujoco": mujoco.__version__, "trimesh": trimesh.__version__,
        "mjx": _version("mujoco-mjx")}, sort_keys=True).encode())
    for names in by_body.values():
        for n in names:
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)
            h.update(np.array([m.geom_type[g], m.geom_dataid[g]], np.int64).tobytes())
            h.update(np.asarray(m.geom_pos[g], np.float64).tobytes())
            h.update(np.asarray(m.geom_quat[g], np.float64).tobytes())
            mid = int(m.geom_dataid[g])
            if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH and mid >= 0:
                va, vn = m.mesh_vertadr[mid], m.mesh_vertnum[mid]
                fa, fn = m.mesh_faceadr[mid], m.mesh_facenum[mid]
                h.update(np.asarray(m.mesh_vert[va:va + vn], np.float64).tobytes())
                h.update(np.asarray(m.mesh_face[fa:fa + fn], np.int64).tobytes())
                h.update(np.int64(m.mesh_graphadr[mid] >= 0).tobytes())
    return h.hexdigest()


def _cache_path(key: str) -> pathlib.Path | None:
    """Where the plan of ``key`` is kept: ``$CRAYON_JAX_HULL_CACHE`` (a folder; ``off``, ``0``
    or empty: nowhere), else ``$CRAYON_JAX_CACHE/hull_budget``."""
    setting = os.environ.get(HULL_CACHE_ENV)
    if setting is None:
        from crayon_jax.sim import panda_assets  # the cache root ($CRAYON_JAX_CACHE)

        return panda_assets.cache_dir() / "hull_budget" / f"{key}.json"
    folder = fileio.cache_dir_setting(setting)
    return None if folder is None else pathlib.Path(folder) / f"{key}.json"


def _make_plan(m: mujoco.MjModel, by_body: dict[str, list[str]], cap: int, tag: str) -> dict:
    """The budget's decisions on the compiled model (pure: the spec is not touched).

    Returns:
      ``{"steps": [...], "repairs": [...]}``; a step is ``["keep", name]``, ``["fixed", name,
      new name, points]`` (a repaired single hull) or ``["merged", [members], new name,
      points]``, in the order the spec is edited; points are body-frame ``[V, 3]`` lists.
    """
    steps: list[list] = []
    repairs: list[str] = []

    def keep_single(body: str, name: str, gid: int) -> None:
        if m.geom_type[gid] != mujoco.mjtGeom.mjGEOM_MESH:
            steps.append(["keep", name])
            return
        verts = _body_frame_vertices(m, gid)
        bad = convex.shape_defect(verts) or convex.mesh_defect(m, int(m.geom_dataid[gid]))
        if bad is None:
            steps.append(["keep", name])
            return
        try:
            pts, note = convex.repair_points(verts)
        except convex.HullError as e:
            raise convex.HullError(f"body {body!r} hull {name!r}: {bad}; repair failed: {e}"
                                   ) from e
        new = f"{name}_fixed"
        steps.append(["fixed", name, new, np.asarray(pts, np.float64).tolist()])
        repairs.append(f"{body}/{name}: {note or bad}; replaced by {new}")

    for body, names in by_body.items():
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names]
        if cap <= 0 or len(names) <= cap:
            for n, g in zip(names, ids, strict=True):
                keep_single(body, n, g)
            continue
        if any(m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH for g in ids):
            raise ValueError(f"hull budget: body {body!r} has non-mesh geoms among {names}")
        verts = [_body_frame_vertices(m, g) for g in ids]
        for k, group in enumerate(merge_groups(verts, cap)):
            if len(group) == 1:
                keep_single(body, names[group[0]], ids[group[0]])
                continue
            mesh_name = f"{body}_{tag}{k}"
            members = [names[i] for i in group]
            try:
                pts, note = convex.repair_points(np.concatenate([verts[i] for i in group]))
            except convex.HullError as e:
                repairs.append(f"{body}/{mesh_name}: merged hull of {members} is defective "
                               f"({e}); fell back to its {len(group)} unmerged hulls")
                for i in group:
                    keep_single(body, names[i], ids[i])
                continue
            if note:
                repairs.append(f"{body}/{mesh_name}: merged hull of {members}: {note}")
            steps.append(["merged", members, mesh_name, np.asarray(pts, np.float64).tolist()])
    return {"steps": steps, "repairs": repairs}


def _apply_plan(spec: mujoco.MjSpec, plan: dict) -> BudgetedHulls:
    """Edits ``spec`` as ``plan`` says (``_make_plan``), in its order."""
    out: list[str] = []
    for step in plan["steps"]:
        if step[0] == "keep":
            out.append(step[1])
        elif step[0] == "fixed":
            geom = spec.geom(step[1])
            out.append(_add_hull(spec, geom, step[2], np.asarray(step[3], np.float64)))
            spec.delete(geom)
        else:
            members = step[1]
            out.append(_add_hull(spec, spec.geom(members[0]), step[2],
                                 np.asarray(step[3], np.float64)))
            for n in members:
                spec.delete(spec.geom(n))
    return BudgetedHulls(tuple(out), tuple(plan["repairs"]))


def merge_link_hulls(spec: mujoco.MjSpec, geoms: tuple[str, ...], cap: int,
                     tag: str = "budget") -> BudgetedHulls:
    """Replaces the mesh geoms ``geoms`` by at most ``cap`` merged hulls per body, in place.

    Bodies with at most ``cap`` of the listed geoms keep them unchanged. A merged geom takes
    the first member's group, contact flags, friction and rgba; the hull geoms of a converted
    object carry no mass (explicit inertials), so dynamics do not change. Every resulting hull
    is checked and, if defective, repaired or (merged hulls) split back into its members
    (module doc). The decisions come from the plan cache where it has them (module doc).

    Args:
      spec: object spec at scale 1 (before ``scale_spec``), modified in place.
      geoms: names of mesh geoms to budget; cap: hulls per body (0 = no budget).
      tag: name infix of the new meshes/geoms (``<body>_<tag><k>``; a repaired single hull
        becomes ``<geom>_fixed``).

    Returns:
      BudgetedHulls.

    Raises:
      ValueError: a body to merge has non-mesh geoms.
      convex.HullError: a single (unmerged) hull that cannot be repaired; the message names
        the body and the hull.
    """
    if not geoms:
        return BudgetedHulls(tuple(geoms))
    by_body: dict[str, list[str]] = {}
    for name in geoms:
        by_body.setdefault(spec.geom(name).parent.name, []).append(name)
    m = _compile_collidable(spec, geoms)
    path = _cache_path(_plan_key(m, by_body, cap, tag))
    plan = None
    if path is not None and path.exists():
        try:
            plan = json.loads(path.read_text())
        except (OSError, ValueError):  # unreadable or half-written elsewhere: work it out again
            plan = None
    if plan is None:
        plan = _make_plan(m, by_body, cap, tag)
        if path is not None:
            try:
                fileio.write_json(path, plan, indent=None)
            except OSError:  # a read-only cache: the plan is still used, just not kept
                pass
    return _apply_plan(spec, plan)
