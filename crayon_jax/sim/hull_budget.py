"""Contact-pair budget of an object scene: merge a link's collision hulls down to a cap.

MJX evaluates every contact pair at every step (no broad phase), so its trial throughput falls
roughly in proportion to the pair count (``reference/mjx_probe.md``: the crossover with 16
native cores is ~12 pairs). A converted link has up to 8 hulls; paired with the three hand
proxies that is 24 pairs for the target link alone. ``merge_link_hulls`` replaces the hulls of
each listed body by at most ``cap`` convex hulls, agglomerating greedily the two hulls whose
merged convex hull adds the least volume (pieces of one panel first, a handle last). Merged
hulls are capped at 64 vertices (farthest-point subset of the merged hull, re-hulled), so they
lie inside the exact merged hull.

Both backends simulate the budgeted scene, so native and MJX run the same geometry; the
budget is a scene property (``Scene.n_pairs``; ``SimConfig.max_link_hulls`` /
``max_parent_hulls``).
"""

from __future__ import annotations

import mujoco
import numpy as np
import trimesh

MAX_HULL_VERTICES = 64


def _volume(points: np.ndarray) -> float:
    try:
        return float(trimesh.convex.convex_hull(points, qhull_options="QbB Pp QJ").volume)
    except Exception:  # degenerate (flat) sets have no volume
        return 0.0


def _farthest_subset(points: np.ndarray, k: int) -> np.ndarray:
    """At most ``k`` of ``points`` [N, 3]: the axis extremes, then farthest-point order."""
    if len(points) <= k:
        return points
    chosen = sorted({int(i) for i in np.concatenate([points.argmin(0), points.argmax(0)])})
    d = np.min(np.linalg.norm(points[:, None] - points[chosen][None], axis=-1), axis=1)
    while len(chosen) < k:
        i = int(d.argmax())
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(points - points[i], axis=1))
    return points[chosen]


def hull_points(points: np.ndarray, max_vertices: int = MAX_HULL_VERTICES) -> np.ndarray:
    """Vertices ``[<= max_vertices, 3]`` of the convex hull of ``points`` (capped, inside it)."""
    v = points
    for _ in range(8):
        try:
            v = np.asarray(trimesh.convex.convex_hull(v, qhull_options="QbB Pp QJ").vertices)
        except Exception:
            return _farthest_subset(np.unique(v, axis=0), max_vertices)
        if len(v) <= max_vertices:
            return v
        v = _farthest_subset(v, max_vertices)
    return v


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


def merge_link_hulls(spec: mujoco.MjSpec, geoms: tuple[str, ...], cap: int,
                     tag: str = "budget") -> tuple[str, ...]:
    """Replaces the mesh geoms ``geoms`` by at most ``cap`` merged hulls per body, in place.

    Bodies with at most ``cap`` of the listed geoms keep them unchanged. A merged geom takes
    the first member's group, contact flags, friction and rgba; the hull geoms of a converted
    object carry no mass (explicit inertials), so dynamics do not change.

    Args:
      spec: object spec at scale 1 (before ``scale_spec``), modified in place.
      geoms: names of mesh geoms to budget; cap: hulls per body (0 = no budget).
      tag: name infix of the new meshes/geoms (``<body>_<tag><k>``).

    Returns:
      the geom names that replace ``geoms`` (unchanged names where nothing was merged).
    """
    if cap <= 0 or not geoms:
        return tuple(geoms)
    by_body: dict[str, list[str]] = {}
    for name in geoms:
        by_body.setdefault(spec.geom(name).parent.name, []).append(name)
    if all(len(v) <= cap for v in by_body.values()):
        return tuple(geoms)
    m = spec.copy().compile()
    out: list[str] = []
    for body, names in by_body.items():
        if len(names) <= cap:
            out.extend(names)
            continue
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n) for n in names]
        if any(m.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH for g in ids):
            raise ValueError(f"hull budget: body {body!r} has non-mesh geoms among {names}")
        verts = [_body_frame_vertices(m, g) for g in ids]
        for k, group in enumerate(merge_groups(verts, cap)):
            first = spec.geom(names[group[0]])
            if len(group) == 1:
                out.append(first.name)
                continue
            pts = hull_points(np.concatenate([verts[i] for i in group]))
            mesh_name = f"{body}_{tag}{k}"
            spec.add_mesh(name=mesh_name, uservert=pts.astype(np.float32).ravel().tolist(),
                          maxhullvert=MAX_HULL_VERTICES)
            first.parent.add_geom(
                name=mesh_name, type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh_name,
                group=first.group, contype=first.contype, conaffinity=first.conaffinity,
                friction=first.friction, rgba=first.rgba, density=0.0)
            out.append(mesh_name)
            for i in group:
                spec.delete(spec.geom(names[i]))
    return tuple(out)
