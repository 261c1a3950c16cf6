"""Patches of MJX's convex-hull collision (the one module using MJX internals, version-guarded).

For converted objects: correct face normals, one kernel per type.

Two problems of mujoco-mjx 3.17.0 with the converter's hulls (measured on 7221, 2026-12-13):

1. **Wrong face normals.** ``mjx._src.mesh.convex`` merges coplanar triangles into polygons and
   takes each polygon's normal from its first, second and last vertex. On long thin polygons
   (hull slivers of door panels, 1 m x 4 cm) those three points are nearly collinear, so the
   normal can point anywhere: on 7221's ``link_0_hull3`` a face normal was -z where the face is
   a -x face, with hull vertices 1.12 m in front of the face plane. The separating-axis test
   then finds a false separating axis, and MJX reports a finger 0.04-0.26 m away where native
   MuJoCo (GJK/EPA on vertices) finds it 0.013-0.021 m inside the hull. ``convex_mesh`` keeps
   MJX's polygons but takes each normal from the whole polygon (Newell's method), oriented
   outward, and rewinds polygons counter-clockwise about it (MJX's clipping expects that).
2. **One narrow-phase kernel per hull.** ``collision_driver`` groups pairs by geom types *and
   mesh id*, so every paired hull traces and compiles its own SAT kernel and compile time grows
   with the hull count. ``collision`` (a drop-in for ``collision_driver.collision``, installed
   while tracing by ``shared_hull_kernels``) pads the hulls of one type pair to common sizes
   and runs them as one vmapped kernel. Padding repeats vertices, faces and edges, which
   changes no support value, separating axis or clipping polygon, so contacts are the same
   (tested against the per-hull kernels).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.metadata
import inspect
import warnings

import jax
import mujoco
import numpy as np
import trimesh
from jax import numpy as jp
from mujoco import mjx
from mujoco.mjx._src import collision_convex as _cc
from mujoco.mjx._src import collision_driver as _cd
from mujoco.mjx._src import math as _math
from mujoco.mjx._src import mesh as _mesh
from mujoco.mjx._src.collision_types import ConvexInfo, GeomInfo
from mujoco.mjx._src.types import ConvexMesh, GeomType

from crayon_jax.geometry import axis_angle_matrix

# The one module that reaches into MJX's private internals (the import-rule test names it; the
# converter's hull check in crayon_jax/convex.py reads only mesh.convex). Written and verified
# against this mujoco-mjx (pyproject pins it); ``check_internals`` lists what it relies on.
MJX_VERSION = "3.17.0"
_NEEDS = {
    _cd: ("collision", "_COLLISION_FUNC", "_contact_groups", "_numeric"),
    _cc: ("_capsule_convex", "_convex_convex", "_sphere_convex"),
    _math: ("make_frame",),
    _mesh: ("_get_edge_normals", "_merge_coplanar", "box", "convex"),
}
_CONVEX_MESH_FIELDS = ("vert", "face", "face_normal", "edge", "edge_face_normal")


def check_internals() -> list[str]:
    """What this module needs of MJX's internals and does not find (``[]``: all present).

    Checks the installed mujoco-mjx version, the private functions called, ``ConvexMesh``'s
    fields (built positionally here), ``collision``'s ``(m, d)`` signature, and the
    ``Model._impl.mesh_convex`` / ``Data._impl.contact, ncon`` fields read and replaced.
    """
    problems = []
    have = importlib.metadata.version("mujoco-mjx")
    if have != MJX_VERSION:
        problems.append(f"mujoco-mjx {have} is installed; sim/mjx_patch.py was verified on "
                        f"{MJX_VERSION}")
    for mod, names in _NEEDS.items():
        problems += [f"{mod.__name__}.{n} is gone" for n in names if not hasattr(mod, n)]
    fields = tuple(f.name for f in dataclasses.fields(ConvexMesh))
    if fields != _CONVEX_MESH_FIELDS:
        problems.append(f"ConvexMesh fields are {fields}, expected {_CONVEX_MESH_FIELDS}")
    if hasattr(_cd, "collision") and list(inspect.signature(_STOCK_COLLISION).parameters) != [
            "m", "d"]:
        problems.append("collision_driver.collision no longer takes (m, d)")
    m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='.1'/></worldbody>"
                                       "</mujoco>")
    mx = mjx.put_model(m)
    dx = mjx.make_data(mx)
    for obj, path in ((mx, ("_impl", "mesh_convex")), (dx, ("_impl", "contact")),
                      (dx, ("_impl", "ncon"))):
        if not hasattr(getattr(obj, path[0], None), path[1]):
            problems.append(f"mjx.{type(obj).__name__}.{'.'.join(path)} is gone")
    return problems


def contacts(d: mjx.Data):
    """The contacts of an ``mjx.Data`` (MJX keeps them in its private ``_impl``): a struct with
    ``geom [ncon, 2]``, ``dist [ncon]`` (< 0: penetrating), ``pos [ncon, 3]``, ``frame``."""
    return d._impl.contact


def _mesh_vert_face(m: mujoco.MjModel, mesh_id: int) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``[V, 3]`` and triangles ``[T, 3]`` of a mesh's convex hull (MuJoCo's graph)."""
    vert_beg = m.mesh_vertadr[mesh_id]
    vert = m.mesh_vert[vert_beg:vert_beg + m.mesh_vertnum[mesh_id]]
    graph = m.mesh_graph[m.mesh_graphadr[mesh_id]:]
    numvert, numface = graph[0], graph[1]
    i = 2 + numvert
    vert_globalid = graph[i:i + numvert]
    i += numvert + numvert + 3 * numface
    face_globalid = graph[i:i + 3 * numface].reshape((-1, 3))
    local = np.zeros(int(vert_globalid.max()) + 1, dtype=np.int64)
    local[vert_globalid] = np.arange(numvert)
    return np.asarray(vert[vert_globalid], dtype=np.float64), local[face_globalid]


def polygon_normals(vert: np.ndarray, face: np.ndarray) -> np.ndarray:
    """Unit normals of polygons by Newell's method (exact for planar, least squares otherwise).

    Args:
      vert: vertices ``[V, 3]``; face: vertex indices ``[F, P]`` in winding order (repeated
        trailing indices allowed).

    Returns:
      ``[F, 3]`` normals following the right-hand rule of the winding.
    """
    p = vert[face]
    n = np.cross(p, np.roll(p, -1, axis=1)).sum(axis=1)
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def convex_mesh(m: mujoco.MjModel, mesh_id: int) -> ConvexMesh:
    """MJX ``ConvexMesh`` of one hull with outward Newell face normals (module doc, item 1).

    Args:
      m: compiled model; mesh_id: the mesh.

    Returns:
      ConvexMesh with vert ``[V, 3]``, face ``[F, P, 3]``, face_normal ``[F, 3]``, edge
      ``[E, 2]``, edge_face_normal ``[E, 2, 3]``.
    """
    vert, tri = _mesh_vert_face(m, mesh_id)
    tm = trimesh.Trimesh(vertices=vert, faces=tri, process=True)
    vert = np.array(tm.vertices)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*coplanar face with more than")
        face = np.array(_mesh._merge_coplanar(m, tm, mesh_id))  # noqa: SLF001  (pinned mjx)
    normal = polygon_normals(vert, face)
    centre = vert.mean(axis=0)
    inward = np.sum(normal * (vert[face].mean(axis=1) - centre), axis=1) < 0
    for f in np.nonzero(inward)[0]:
        row = face[f]
        k = len(row) - int(np.argmax(row[::-1] != row[-1])) + 1  # drop the trailing repeats
        uniq = row[:k][::-1]
        face[f] = np.concatenate([uniq, np.full(len(row) - k, uniq[-1])])
    normal = np.where(inward[:, None], -normal, normal)
    edge, edge_face_normal = _mesh._get_edge_normals(face, normal)  # noqa: SLF001
    c = ConvexMesh(vert, vert[face], normal, edge, edge_face_normal)
    return jax.tree_util.tree_map(lambda x: jp.array(x, dtype=jp.float32)
                                  if x.dtype.kind == "f" else jp.array(x), c)


def put_model(m: mujoco.MjModel) -> mjx.Model:
    """``mjx.put_model`` with every collision mesh processed by ``convex_mesh``."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*coplanar face with more than")
        mm = mjx.put_model(m)
    meshes = tuple(None if c is None else convex_mesh(m, i)
                   for i, c in enumerate(mm._impl.mesh_convex))
    return mm.replace(_impl=mm._impl.replace(mesh_convex=meshes))


def hull_face_violation(mesh: ConvexMesh) -> float:
    """Largest distance of a hull vertex in front of one of its face planes (m); ~0 if valid."""
    v, f, n = (np.asarray(x, np.float64) for x in (mesh.vert, mesh.face, mesh.face_normal))
    return float(np.einsum("fvk,fk->fv", v[None] - f[:, :1], n).max())


def _concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _pad(x, n: int, axis: int = 0):
    xp = np if isinstance(x, np.ndarray) else jp
    width = [(0, 0)] * x.ndim
    width[axis] = (0, n - x.shape[axis])
    return xp.pad(x, width, mode="edge")


def stack_meshes(meshes: list[ConvexMesh]) -> ConvexMesh:
    """Pads hulls to common sizes by repeating their last vertex/face/edge and stacks them.

    Concrete hulls (a model closed over by the traced function) are padded in numpy, so the
    result enters the program as constants; traced ones with jnp.

    Returns:
      ConvexMesh whose fields have a leading axis ``[n_mesh, ...]``.
    """
    if all(_concrete(x) for c in meshes for x in jax.tree_util.tree_leaves(c)):
        meshes = [jax.tree_util.tree_map(np.asarray, c) for c in meshes]
        xp = np
    else:
        xp = jp
    nv = max(c.vert.shape[0] for c in meshes)
    nf = max(c.face.shape[0] for c in meshes)
    npv = max(c.face.shape[1] for c in meshes)
    ne = max(c.edge.shape[0] for c in meshes)
    out = []
    for c in meshes:
        face = _pad(_pad(c.face, npv, axis=1), nf)
        out.append(ConvexMesh(_pad(c.vert, nv), face, _pad(c.face_normal, nf),
                              _pad(c.edge, ne), _pad(c.edge_face_normal, ne)))
    return jax.tree_util.tree_map(lambda *x: xp.stack(x), *out)


def _cap_cvx(cap, cvx):
    dist, pos, n = _cc._capsule_convex(cap, cvx)  # noqa: SLF001
    return dist, pos, jax.vmap(_math.make_frame)(n)


_LINE = [False]  # edge contacts spread along their line (edge_as_points); set while tracing
LINE_TILT = 0.02  # rad: edge_as_points' tilt of the box


def _cvx_cvx(c1, c2):
    dist, pos, n = _cc._convex_convex(c1, c2)  # noqa: SLF001
    if _LINE[0]:
        dist, pos = edge_as_points(c1, c2, dist, pos, n)
    return dist, pos, jax.vmap(_math.make_frame)(n)


def edge_as_points(c1, c2, dist, pos, n, min_sep: float = 1e-3):
    """MJX's one-point edge contact spread along the line where the shapes touch.

    MJX's box-hull narrow phase (``collision_convex._convex_convex``) gives a face contact
    as a clipped patch of up to 4 points but an edge contact (its separating-axis test
    picked an edge pair) as one point, ``dist = [d, 1, 1, 1]`` (1: an empty slot). Where a
    finger pad lies along a handle's edge (a line contact) it then holds the handle at one
    point per finger, and the handle slips through (native MuJoCo holds it:
    ``benchmarks/regrasp_mjx_probe.py``). Here the box ``c1`` is tilted by +-``LINE_TILT``
    about the two axes across the contact normal and the narrow phase run again: a tilt
    moves the contact to one end of the line. Slot 0 keeps the untilted point; each tilt's
    point more than ``min_sep`` from the points kept before it fills the next slot, at the
    untilted depth ``d``; the rest stay empty, so a point contact stays one point. Face
    contacts pass unchanged.

    Args:
      c1: the box (``mesh.box`` info); c2: the hull; dist ``[4]``, pos ``[4, 3]``, n
        ``[4, 3]``: ``_convex_convex(c1, c2)``'s output; min_sep: metres.

    Returns:
      ``(dist [4], pos [4, 3])``.
    """
    edge = (dist[0] < 1.0) & jp.all(dist[1:] >= 1.0)
    frame = _math.make_frame(n[0])  # n: [4, 3], one normal per slot
    kept_pos, kept_ok = [pos[0]], [jp.array(True)]
    for axis, sgn in ((frame[1], 1.0), (frame[1], -1.0), (frame[2], 1.0), (frame[2], -1.0)):
        d_t, p_t, _ = _cc._convex_convex(  # noqa: SLF001
            c1.replace(mat=axis_angle_matrix(axis, jp.asarray(sgn * LINE_TILT)) @ c1.mat), c2)
        far = jp.all(jp.array([~ok | (jp.linalg.norm(p_t[0] - q) > min_sep)
                               for q, ok in zip(kept_pos, kept_ok, strict=True)]))
        kept_pos.append(p_t[0])
        kept_ok.append((d_t[0] < 1.0) & far)
    # the first 3 accepted tilt points fill slots 1-3 in order
    ok = jp.stack(kept_ok[1:])
    order = jp.argsort(~ok, stable=True)[:3]
    cand = jp.stack(kept_pos[1:])
    slot_pos = jp.concatenate([pos[:1], cand[order]])
    slot_dist = jp.concatenate([dist[:1], jp.where(ok[order], dist[0], 1.0)])
    return jp.where(edge, slot_dist, dist), jp.where(edge, slot_pos, pos)


def _sph_cvx(s, c):
    dist, pos, n = _cc._sphere_convex(s, c)  # noqa: SLF001
    return dist, pos, _math.make_frame(n)


# geom-type pairs (ordered as collision_driver orders them) whose mesh side is batched here
_BATCHED = {
    (GeomType.SPHERE, GeomType.MESH): (_sph_cvx, 1),
    (GeomType.CAPSULE, GeomType.MESH): (_cap_cvx, 2),
    (GeomType.BOX, GeomType.MESH): (_cvx_cvx, 4),
}


def box_info(pos, mat, size) -> ConvexInfo:
    """One box geom as the box-hull narrow phase takes it (``mesh.box`` expects a batch of
    geoms, as ``_collide_batched`` passes them: this runs a batch of one and unbatches).

    Args:
      pos: ``[3]``; mat: ``[3, 3]``; size: ``[3]`` half-extents.
    Returns: ConvexInfo with ``vert [8, 3]``, ``face`` and the box's edges.
    """
    box = _mesh.box(GeomInfo(jp.asarray(pos)[None], jp.asarray(mat).reshape(1, 3, 3),
                             jp.asarray(size)[None]))
    return box.replace(**{k: getattr(box, k)[0] for k in ("pos", "mat", "size", "vert", "face")})


def _collide_batched(m, d, types, geom, mesh_ids):
    """One vmapped narrow phase for pairs (primitive, hull) of one type pair; mesh per pair."""
    fn, ncon = _BATCHED[types]
    g1, g2 = geom.T
    info1 = GeomInfo(d.geom_xpos[g1], d.geom_xmat[g1], m.geom_size[g1])
    axes1 = 0
    if types[0] == GeomType.BOX:
        info1 = _mesh.box(info1)
        axes1 = jax.tree_util.tree_map(lambda x: None, info1).replace(
            pos=0, mat=0, size=0, face=0, vert=0)
    uniq, idx = np.unique(mesh_ids, return_inverse=True)
    stacked = stack_meshes([m._impl.mesh_convex[i] for i in uniq])
    per_pair = jax.tree_util.tree_map(lambda x: x[idx], stacked)  # numpy: constants
    info2 = ConvexInfo(d.geom_xpos[g2], d.geom_xmat[g2], m.geom_size[g2], **vars(per_pair))
    dist, pos, frame = jax.vmap(fn, in_axes=(axes1, 0))(info1, info2)
    if ncon > 1:
        dist, pos, frame = (jp.concatenate(x) for x in (dist, pos, frame))
    return dist, pos, frame, ncon


def _mesh_cost(c: ConvexMesh) -> int:
    """Padded-work proxy of a hull in the SAT kernels: edge pairs dominate, then faces."""
    return int(c.edge.shape[0]) * 12 + int(c.face.shape[0]) * int(c.face.shape[1])


def partition_meshes(costs: list[int], k: int) -> list[int]:
    """Splits meshes into at most ``k`` buckets that minimise the padded work.

    Meshes sorted by cost are cut into contiguous runs; a run costs (its size) x (its largest
    cost), as every member is padded to the largest. Exact dynamic programme (n is small).

    Args:
      costs: per-mesh cost ``[n]``; k: bucket budget >= 1.

    Returns:
      bucket index per mesh ``[n]`` (0 = cheapest run).
    """
    n = len(costs)
    order = np.argsort(costs, kind="stable")
    c = np.asarray(costs, dtype=np.int64)[order]
    k = max(1, min(k, n))
    best = np.full((k + 1, n + 1), np.inf)
    cut = np.zeros((k + 1, n + 1), dtype=np.int64)
    best[0, 0] = 0
    for j in range(1, k + 1):
        for i in range(1, n + 1):
            for s in range(j - 1, i):
                v = best[j - 1, s] + (i - s) * c[i - 1]
                if v < best[j, i]:
                    best[j, i], cut[j, i] = v, s
    j = int(np.argmin(best[1:, n])) + 1
    out_sorted, i = np.zeros(n, dtype=np.int64), n
    while j > 0:
        s = cut[j, i]
        out_sorted[s:i] = j - 1
        i, j = s, j - 1
    out = np.zeros(n, dtype=np.int64)
    out[order] = out_sorted
    return [int(b) for b in out]


_BUCKETS = [1]  # kernels per (type pair, condim); set by shared_hull_kernels


def collision(m: mjx.Model, d: mjx.Data) -> mjx.Data:
    """``collision_driver.collision`` with (primitive, hull) pairs batched per type pair.

    Same contacts as MJX's (item 2 of the module doc); only their order differs, grouped by
    condim as MJX groups them. The hulls of one type pair run as at most ``_BUCKETS[0]``
    kernels (``partition_meshes``). Other type pairs run MJX's functions unchanged.
    """
    if d._impl.ncon == 0:
        return d
    if _cd._numeric(m, "max_geom_pairs") > -1 or _cd._numeric(m, "max_contact_points") > -1:
        return _STOCK_COLLISION(m, d)  # their culling is per MJX group; keep MJX's semantics
    groups = _cd._contact_groups(m, d)
    meshes: dict = {}
    for key in groups:
        types = tuple(int(t) for t in key.types)
        if types in _BATCHED:
            meshes.setdefault((types, key.condim), set()).add(int(key.data_ids[1]))
    bucket = {}
    for tk, ids in meshes.items():
        ids = sorted(ids)
        costs = [_mesh_cost(m._impl.mesh_convex[i]) for i in ids]
        parts = partition_meshes(costs, _BUCKETS[0])
        bucket.update({(tk, i): b for i, b in zip(ids, parts, strict=True)})
    merged: dict = {}
    for key, contact in groups.items():
        tk = (tuple(int(t) for t in key.types), key.condim)
        mk = (*tk, bucket[(tk, int(key.data_ids[1]))]) if tk[0] in _BATCHED else key
        merged.setdefault(mk, []).append((key, contact))
    condim_groups: dict = {}
    for mk, items in merged.items():
        if isinstance(mk, tuple):
            contact = jax.tree_util.tree_map(lambda *x: jp.concatenate(x), *[c for _, c in items])
            mesh_ids = np.concatenate([np.full(c.geom.shape[0], k.data_ids[1]) for k, c in items])
            dist, pos, frame, ncon = _collide_batched(m, d, mk[0], contact.geom, mesh_ids)
            condim = mk[1]
        else:
            (key, contact), = items
            func = _cd._COLLISION_FUNC[key.types]
            ncon = func.ncon
            dist, pos, frame = func(m, d, key, contact.geom)
            condim = key.condim
        if ncon > 1:
            contact = jax.tree_util.tree_map(lambda x, r=ncon: jp.repeat(x, r, axis=0), contact)
        condim_groups.setdefault(condim, []).append(contact.replace(dist=dist, pos=pos,
                                                                    frame=frame))
    contacts = sum([condim_groups[k] for k in sorted(condim_groups)], [])
    contact = jax.tree_util.tree_map(lambda *x: jp.concatenate(x), *contacts)
    return d.tree_replace({"_impl.contact": contact})


_STOCK_COLLISION = getattr(_cd, "collision", None)
_CHECKED: list[str] | None = None


def _guard() -> None:
    """Version guard, once per process: missing internals raise, another version warns."""
    global _CHECKED
    if _CHECKED is None:
        _CHECKED = check_internals()
        missing = [p for p in _CHECKED if not p.startswith("mujoco-mjx ")]
        if missing:
            raise RuntimeError("sim/mjx_patch.py cannot patch this MJX (set SimConfig."
                               "hull_buckets = 0 for MJX's own collision): " + "; ".join(missing))
        if _CHECKED:
            warnings.warn(_CHECKED[0] + "; run tests/sim/test_mjx_patch.py", stacklevel=3)


@contextlib.contextmanager
def shared_hull_kernels(enabled: bool = True, buckets: int = 1, line_contacts: bool = False):
    """While active, MJX's forward pass (``mjx.step``) traces ``collision`` instead of MJX's.

    Use around tracing (``jit(...).lower`` or the first call); compiled programs keep whatever
    was traced.

    Args:
      enabled: False leaves MJX's own collision in place.
      buckets: kernels per geom-type pair (1: fastest compile; more: less padded work).
      line_contacts: box-hull edge contacts spread along their line (``edge_as_points``).
    """
    if not enabled:
        yield
        return
    _guard()
    _cd.collision, old, old_line = collision, _BUCKETS[0], _LINE[0]
    _BUCKETS[0], _LINE[0] = int(buckets), bool(line_contacts)
    try:
        yield
    finally:
        _cd.collision, _BUCKETS[0], _LINE[0] = _STOCK_COLLISION, old, old_line
