"""Convex hulls that MuJoCo and MJX accept: degeneracy checks and repair (host numpy).

A leaf module (numpy, trimesh, mujoco; MJX and JAX imported by the first check) shared by the
converter (``assets/``) and the contact-pair budget (``sim/hull_merge.py``), so both judge and
repair a hull the same way.

A hull is *defective* when it has fewer than 4 distinct points, is thinner than
``MIN_THICKNESS / 2`` along one principal axis (planar: a cap or a sliver) or two (collinear: a
needle), or when MJX's own mesh preprocessing (``mujoco.mjx._src.mesh.convex``, run by
``mjx.put_model``) fails on it, gives a non-finite face normal (a zero-area face: the
``invalid value encountered in divide`` warning) or fewer than 4 faces. The repair rule
(``repair_points``): snap the points to a 1 µm grid (near-duplicate vertices, which trimesh
merges inside MJX and so leaves zero-area faces), thicken every principal axis thinner than
``MIN_THICKNESS / 2`` by ``MIN_THICKNESS`` (points copied ±half along it), re-hull capped at
``max_vertices``; if that still fails, the caller falls back (merged hulls: to their members).
The converter thickens flat pieces to ``MIN_THICKNESS``, so its hulls are never flagged as
thin; the half-thickness threshold leaves them (and every hull of the shared objects) as they
are.
"""

from __future__ import annotations

import contextlib
import io
import warnings

import mujoco
import numpy as np
import trimesh

MIN_THICKNESS = 0.002  # m: the converter's thickening of flat pieces (HullConfig.min_thickness)
SNAP = 1e-6  # m: grid that merges near-duplicate points
MAX_VERTICES = 64  # MJX wants <= 64 vertices per hull


class HullError(ValueError):
    """A hull could not be made acceptable; the message names the hull and why."""


def principal_extents(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Extents of ``points`` ``[N, 3]`` along their principal axes.

    Returns:
      (extents ``[3]`` in m, largest first; axes ``[3, 3]``, one unit axis per row).
    """
    p = np.asarray(points, np.float64)
    _, _, vt = np.linalg.svd(p - p.mean(0), full_matrices=True)
    proj = p @ vt.T
    return proj.max(0) - proj.min(0), vt


def shape_defect(points: np.ndarray, min_thickness: float = MIN_THICKNESS) -> str | None:
    """Why ``points`` ``[N, 3]`` cannot make a solid hull (None if they can).

    Returns:
      ``"too few points (k)"``, ``"collinear (needle: ...)"``, ``"planar (... thick)"`` or None.
    """
    p = _snapped(points)
    if len(p) < 4:
        return f"too few points ({len(p)} distinct, need 4)"
    ext, _ = principal_extents(p)
    if ext[1] < 0.5 * min_thickness:
        return (f"collinear (needle: {ext[0]:.3g} m long, {ext[1]:.2g} x {ext[2]:.2g} m "
                f"across, under {0.5 * min_thickness:g} m)")
    if ext[2] < 0.5 * min_thickness:
        return f"planar ({ext[2]:.2g} m thick, under {0.5 * min_thickness:g} m)"
    return None


def _host_jax():
    """Context that puts JAX's eager ops on the CPU device where an accelerator is the default
    and a CPU backend is present, else does nothing. MJX's mesh preprocessing
    converts each new array shape with a small compiled program; on a GPU host these would be
    GPU compiles and transfers (a scene build checks ~20 hulls), for a verdict the host reads
    back at once."""
    import jax

    if jax.default_backend() == "cpu":
        return contextlib.nullcontext()

    try:
        cpu = jax.devices("cpu")[0]
    except RuntimeError:  # JAX_PLATFORMS without cpu
        return contextlib.nullcontext()
    return jax.default_device(cpu)


def mesh_defect(m: mujoco.MjModel, mesh_id: int) -> str | None:
    """Why MJX's mesh preprocessing rejects mesh ``mesh_id`` of a compiled model (None if not).

    Runs ``mujoco.mjx._src.mesh.convex``, the function ``mjx.put_model`` runs on every
    collision mesh, with its warnings caught.

    Raises:
      ValueError: MuJoCo built no hull for the mesh (no geom of it collides or is paired);
        ``points_defect`` checks such a mesh's points instead.
    """
    # pinned mujoco-mjx (pyproject); its first import prints "Failed to import warp" lines
    # (the optional Warp backend, never used), once per process: a converter worker's
    with contextlib.redirect_stdout(io.StringIO()):
        from mujoco.mjx._src import mesh as mjx_mesh

    if m.mesh_graphadr[mesh_id] < 0:
        raise ValueError(f"mesh {mesh_id} has no convex hull in this model (no geom of it "
                         "collides or is paired); check its points with points_defect")
    try:
        with warnings.catch_warnings(record=True) as caught, _host_jax():
            warnings.simplefilter("always")
            c = mjx_mesh.convex(m, mesh_id)
    except Exception as e:  # noqa: BLE001 - any failure of MJX's preprocessing is the verdict
        first = str(e).strip().splitlines()[0] if str(e).strip() else ""
        return f"MJX mesh preprocessing failed: {type(e).__name__}: {first}"
    normal = np.asarray(c.face_normal)
    if any(issubclass(w.category, RuntimeWarning) for w in caught) or not np.all(
            np.isfinite(normal)):
        return "zero-area face in MJX's hull (non-finite face normal)"
    if normal.shape[0] < 4:
        return f"MJX's hull has {normal.shape[0]} face(s), a solid needs >= 4"
    return None


def points_defect(points: np.ndarray, min_thickness: float = MIN_THICKNESS,
                  max_vertices: int = MAX_VERTICES) -> str | None:
    """Why the hull of ``points`` ``[N, 3]`` is defective (module doc), or None.

    Compiles a one-mesh model (as the scene would, ``maxhullvert=max_vertices``) and runs MJX's
    preprocessing on it after the shape checks.
    """
    bad = shape_defect(points, min_thickness)
    if bad:
        return bad
    spec = mujoco.MjSpec()
    spec.add_mesh(name="hull", uservert=np.asarray(points, np.float32).ravel().tolist(),
                  maxhullvert=max_vertices)
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="hull")
    try:
        m = spec.compile()
    except ValueError as e:
        return f"MuJoCo could not compile it: {str(e).strip().splitlines()[0]}"
    return mesh_defect(m, 0)


def farthest_subset(points: np.ndarray, k: int) -> np.ndarray:
    """At most ``k`` of ``points`` ``[N, 3]``: the axis extremes, then farthest-point order."""
    if len(points) <= k:
        return points
    chosen = sorted({int(i) for i in np.concatenate([points.argmin(0), points.argmax(0)])})
    d = np.min(np.linalg.norm(points[:, None] - points[chosen][None], axis=-1), axis=1)
    while len(chosen) < k:
        i = int(d.argmax())
        chosen.append(i)
        d = np.minimum(d, np.linalg.norm(points - points[i], axis=1))
    return points[chosen]


def hull_points(points: np.ndarray, max_vertices: int = MAX_VERTICES) -> np.ndarray:
    """Vertices ``[<= max_vertices, 3]`` of the convex hull of ``points`` (capped, inside it)."""
    v = points
    for _ in range(8):
        try:
            v = np.asarray(trimesh.convex.convex_hull(v, qhull_options="QbB Pp QJ").vertices)
        except Exception:  # noqa: BLE001 - qhull rejects flat sets; keep the extremes
            return farthest_subset(np.unique(v, axis=0), max_vertices)
        if len(v) <= max_vertices:
            return v
        v = farthest_subset(v, max_vertices)
    return v


def thicken(points: np.ndarray, min_thickness: float = MIN_THICKNESS) -> np.ndarray:
    """``points`` ``[N, 3]`` with every principal axis thinner than ``min_thickness / 2`` thickened.

    The points are snapped to the ``SNAP`` grid and deduplicated; along each thin principal
    axis (one for a plane, two for a needle) they are copied ``±min_thickness / 2``, so the
    result is at least ``min_thickness`` thick there and stays within ``min_thickness / 2`` of
    the input.

    Returns:
      points ``[M, 3]`` (M = N, 2 N or 4 N after deduplication).
    """
    p = _snapped(points)
    if len(p) == 0:
        return p
    ext, axes = principal_extents(p) if len(p) > 1 else (np.zeros(3), np.eye(3))
    for k in (1, 2):
        if ext[k] < 0.5 * min_thickness:
            half = 0.5 * min_thickness * axes[k]
            p = np.concatenate([p + half, p - half])
    if len(p) < 4:  # a single point (or two): grow along the third axis too
        half = 0.5 * min_thickness * axes[0]
        p = np.concatenate([p + half, p - half])
    return p


def repair_points(points: np.ndarray, min_thickness: float = MIN_THICKNESS,
                  max_vertices: int = MAX_VERTICES) -> tuple[np.ndarray, str | None]:
    """Hull vertices of ``points`` ``[N, 3]`` that MJX accepts (module doc: the repair rule).

    Returns:
      (vertices ``[<= max_vertices, 3]``, note): note is None when the plain capped hull was
      already fine, else what was wrong and what was done.

    Raises:
      HullError: even the thickened, re-hulled points are defective (the message says why).
    """
    pts = hull_points(np.asarray(points, np.float64), max_vertices)
    bad = points_defect(pts, min_thickness, max_vertices)
    if bad is None:
        return pts, None
    grown = thicken(points, min_thickness)
    fixed = hull_points(grown, max_vertices)
    still = points_defect(fixed, min_thickness, max_vertices)
    if still is None:
        snapped = _snapped(points)
        ext = principal_extents(snapped)[0] if len(snapped) > 1 else np.zeros(3)
        n_thin = int(np.sum(ext[1:] < 0.5 * min_thickness))
        how = f"thickened along {n_thin} axis(es) to >= {min_thickness:g} m, " if n_thin else ""
        return fixed, f"{bad}: snapped to a {SNAP:g} m grid, {how}re-hulled"
    raise HullError(f"{bad}; after thickening: {still}")


def _snapped(points: np.ndarray) -> np.ndarray:
    return np.unique(np.round(np.asarray(points, np.float64) / SNAP) * SNAP, axis=0)
