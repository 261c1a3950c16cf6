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
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import trimesh

from crayon_jax import convex

MAX_HULL_VERTICES = convex.MAX_VERTICES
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
    while len(groups) > cap:
        best, pair = np.inf, (0, 1)
        for a in range(len(groups)):
            for b in range(a + 1, len(groups)):
                grow = _volume(np.concatenate([pts[a], pts[b]])) - vol[a] - vol[b]
                if grow < best:
                    best, pair = grow, (a, b)
        a, b = pair
        groups[a] = sorted(groups[a] + groups[b])
        pts[a] = np.concatenate([pts[a], pts[b]])
        vol[a] = _volume(pts[a])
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


def merge_link_hulls(spec: mujoco.MjSpec, geoms: tuple[str, ...], cap: int,
                     tag: str = "budget") -> BudgetedHulls:
    """Replaces the mesh geoms ``geoms`` by at most ``cap`` merged hulls per body, in place.

    Bodies with at most ``cap`` of the listed geoms keep them unchanged. A merged geom takes
    the first member's group, contact flags, friction and rgba; the hull geoms of a converted
    object carry no mass (explicit inertials), so dynamics do not change. Every resulting hull
    is checked and, if defective, repaired or (merged hulls) split back into its members
    (module doc).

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
    out: list[str] = []
    repairs: list[str] = []

    def keep_single(body: str, name: str, gid: int) -> str:
        if m.geom_type[gid] != mujoco.mjtGeom.mjGEOM_MESH:
            return name
        verts = _body_frame_vertices(m, gid)
        bad = convex.shape_defect(verts) or convex.mesh_defect(m, int(m.geom_dataid[gid]))
        if bad is None:
            return name
        try:
            pts, note = convex.repair_points(verts)
        except convex.HullError as e:
            raise convex.HullError(f"body {body!r} hull {name!r}: {bad}; repair failed: {e}"
                                   ) from e
        geom = spec.geom(name)
        new = _add_hull(spec, geom, f"{name}_fixed", pts)
        spec.delete(geom)
        repairs.append(f"{body}/{name}: {note or bad}; replaced by {new}")
        return new

    for body, names in by_body.items():
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names]
        if cap <= 0 or len(names) <= cap:
            out.extend(keep_single(body, n, g) for n, g in zip(names, ids, strict=True))
            continue
        if any(m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH for g in ids):
            raise ValueError(f"hull budget: body {body!r} has non-mesh geoms among {names}")
        verts = [_body_frame_vertices(m, g) for g in ids]
        for k, group in enumerate(merge_groups(verts, cap)):
            if len(group) == 1:
                out.append(keep_single(body, names[group[0]], ids[group[0]]))
                continue
            mesh_name = f"{body}_{tag}{k}"
            members = [names[i] for i in group]
            try:
                pts, note = convex.repair_points(np.concatenate([verts[i] for i in group]))
            except convex.HullError as e:
                repairs.append(f"{body}/{mesh_name}: merged hull of {members} is defective "
                               f"({e}); fell back to its {len(group)} unmerged hulls")
                out.extend(keep_single(body, names[i], ids[i]) for i in group)
                continue
            if note:
                repairs.append(f"{body}/{mesh_name}: merged hull of {members}: {note}")
            out.append(_add_hull(spec, spec.geom(members[0]), mesh_name, pts))
            for n in members:
                spec.delete(spec.geom(n))
    return BudgetedHulls(tuple(out), tuple(repairs))
