"""Visual and collision geometry for one URDF link (host-only, offline).

Visual: every `visual` mesh of a link is read with its `.mtl` materials (our own small OBJ/MTL
reader, so texture paths such as `../images/texture_0.jpg` resolve), placed in the link frame
and merged into one mesh per distinct material (colour + texture), because a MuJoCo mesh geom
carries a single material.

Collision: the link's `collision` meshes (the visual ones if it has none) become convex hulls
in the link frame, each with at most `max_hull_vertices` vertices, at most `max_hulls` per link,
tiny slivers dropped. Two methods (see `HullConfig.method`):

- "coacd": CoACD 1.0.14 on the merged link mesh (cavity-preserving; seconds per link).
- "parts": one convex hull per source piece (mesh file), then hulls are merged greedily
  (smallest bounding-box growth first) until at most `max_hulls` remain. Fast, but fills
  cavities of concave pieces (a bucket becomes a solid).
- "hybrid" (default): as "parts", but a piece whose own hull over-covers it (the p90 distance
  from hull-surface samples to the piece surface exceeds `concave_tol`) is split by CoACD
  first. CoACD time is spent only where it changes the shape.

Decompositions are cached on disk as `.npz`: a link's final hulls keyed by a hash of its pieces
and the whole `HullConfig`, and each CoACD split keyed by the piece and the CoACD settings only
(so re-converting with another `max_hulls` skips the expensive part).

Imports beyond numpy/trimesh/mujoco: `coacd` (the decomposition the issue asks for) and
`scipy.spatial` (trimesh's own dependency for nearest-point queries), both imported lazily.
"""

from __future__ import annotations

import dataclasses
import hashlib
from pathlib import Path

import numpy as np
import trimesh

from crayon_jax import convex, fileio


class MeshError(ValueError):
    """A mesh file is missing, unreadable or degenerate; the message names the file."""


@dataclasses.dataclass(frozen=True)
class Material:
    """A render material: `rgba` [4] in [0, 1], `texture` = absolute source image path or None."""

    rgba: tuple[float, float, float, float]
    texture: str | None = None


@dataclasses.dataclass
class VisualMesh:
    """A triangle mesh with one material.

    Attributes:
      vertices: [V, 3] float64, link frame.
      faces: [F, 3] int64 vertex indices.
      uv: [V, 2] texture coordinates (OBJ convention, v up) or None.
      material: its `Material`.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None
    material: Material


@dataclasses.dataclass(frozen=True)
class HullConfig:
    """Collision decomposition settings.

    Attributes:
      method: "hybrid", "coacd" or "parts" (see module docstring).
      concave_tol: "hybrid" sends a piece to CoACD if its hull over-covers it by more (m).
      max_hulls: cap on convex hulls per link.
      max_hull_vertices: cap on vertices per hull (MJX wants <= 64).
      sliver_volume_frac: drop hulls whose volume is below this fraction of the link's largest.
      min_thickness: flat pieces (zero volume) are thickened to this many metres.
      coacd_max_hulls: CoACD's own cap per concave piece; independent of `max_hulls` so cached
        splits are reused when only the merge target changes.
      coacd_threshold, coacd_preprocess_mode, coacd_preprocess_resolution, coacd_resolution,
      coacd_mcts_iterations:
        CoACD parameters (concavity threshold and search effort; lower effort = faster).
        The defaults are ~2.5x faster than CoACD's own at equal measured quality on PartNet
        (mjcf_assets/README.md). preprocess_mode "off" segfaults on PartNet meshes: keep "auto".
    """

    method: str = "hybrid"
    max_hulls: int = 8
    max_hull_vertices: int = 64
    concave_tol: float = 0.03
    sliver_volume_frac: float = 1e-3
    min_thickness: float = 0.002
    coacd_threshold: float = 0.1
    coacd_max_hulls: int = 8
    coacd_preprocess_mode: str = "auto"
    coacd_preprocess_resolution: int = 20
    coacd_resolution: int = 500
    coacd_mcts_iterations: int = 20

    def key(self) -> str:
        """Stable text of every field, used in cache keys."""
        return repr(dataclasses.astuple(self))

    def coacd_key(self) -> str:
        """Stable text of the fields that decide a CoACD split (its cache key)."""
        return repr(
            (
                self.coacd_threshold,
                self.coacd_max_hulls,
                self.coacd_preprocess_mode,
                self.coacd_preprocess_resolution,
                self.coacd_resolution,
                self.coacd_mcts_iterations,
                self.max_hull_vertices,
            )
        )


# ---------------------------------------------------------------------------------------------
# OBJ / MTL reading


def _parse_mtl(path: Path) -> dict[str, Material]:
    mats: dict[str, Material] = {}
    if not path.is_file():
        return mats
    name, kd, alpha, tex = None, (0.8, 0.8, 0.8), 1.0, None

    def flush():
        if name is not None:
            mats[name] = Material((*kd, alpha), tex)

    for line in path.read_text(errors="replace").splitlines():
        parts = line.strip().split()
        if not parts:
            continue
        key = parts[0]
        if key == "newmtl":
            flush()
            name, kd, alpha, tex = " ".join(parts[1:]), (0.8, 0.8, 0.8), 1.0, None
        elif key == "Kd" and len(parts) >= 4:
            kd = tuple(min(max(float(v), 0.0), 1.0) for v in parts[1:4])
        elif key == "d" and len(parts) >= 2:
            alpha = min(max(float(parts[1]), 0.0), 1.0)
        elif key == "map_Kd" and len(parts) >= 2:
            p = (path.parent / parts[-1]).resolve()
            tex = str(p) if p.is_file() else None
    flush()
    return mats


def load_obj(path: str | Path) -> list[VisualMesh]:
    """Read an OBJ file (v, vt, f, usemtl, mtllib) into one `VisualMesh` per material used.

    Polygons are fan-triangulated; a corner (v, vt) pair becomes one output vertex. Faces with
    repeated vertices are dropped.

    Args:
      path: the .obj file.
    Returns:
      list of `VisualMesh` in the OBJ's own frame (may be empty if the file has no faces).
    Raises:
      MeshError: the file is missing or unreadable.
    """
    path = Path(path)
    if not path.is_file():
        raise MeshError(f"mesh file not found: {path} (check the URDF's mesh filename)")
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise MeshError(f"cannot read mesh {path}: {e}") from e
    verts, uvs, mats = [], [], {}
    groups: dict[str, list] = {}
    cur = ""
    try:
        for line in text.splitlines():
            if not line or line[0] == "#":
                continue
            parts = line.split()
            if not parts:
                continue
            key = parts[0]
            if key == "v":
                verts.append((float(parts[1]), float(parts[2]), float(parts[3])))
            elif key == "vt":
                uvs.append((float(parts[1]), float(parts[2]) if len(parts) > 2 else 0.0))
            elif key == "f":
                corners = []
                for tok in parts[1:]:
                    ids = tok.split("/")
                    vi = int(ids[0])
                    ti = int(ids[1]) if len(ids) > 1 and ids[1] else 0
                    vi = vi - 1 if vi > 0 else len(verts) + vi
                    ti = ti - 1 if ti > 0 else (len(uvs) + ti if ti < 0 else -1)
                    corners.append((vi, ti))
                g = groups.setdefault(cur, [])
                for k in range(1, len(corners) - 1):
                    g.append((corners[0], corners[k], corners[k + 1]))
            elif key == "usemtl":
                cur = " ".join(parts[1:])
            elif key == "mtllib":
                mats.update(_parse_mtl(path.parent / " ".join(parts[1:])))
    except (ValueError, IndexError) as e:
        raise MeshError(f"malformed OBJ {path}: {e}") from e
    v = np.asarray(verts, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(uvs, dtype=np.float64).reshape(-1, 2)
    out = []
    for mname, tris in groups.items():
        c = np.asarray(tris, dtype=np.int64).reshape(-1, 3, 2)
        if c.size and (c[..., 0].max() >= len(v) or c[..., 0].min() < 0):
            raise MeshError(f"malformed OBJ {path}: face refers to a missing vertex")
        mat = mats.get(mname, Material((0.8, 0.8, 0.8, 1.0)))
        has_uv = mat.texture is not None and len(t) > 0 and bool((c[..., 1] >= 0).all())
        if has_uv and c[..., 1].max() >= len(t):
            raise MeshError(f"malformed OBJ {path}: face refers to a missing texcoord")
        if not has_uv:
            c[..., 1] = 0
            mat = Material(mat.rgba, None)
        pairs, inv = np.unique(c.reshape(-1, 2), axis=0, return_inverse=True)
        faces = inv.reshape(-1, 3)
        keep = (
            (faces[:, 0] != faces[:, 1])
            & (faces[:, 1] != faces[:, 2])
            & (faces[:, 0] != faces[:, 2])
        )
        faces = faces[keep]
        if not len(faces):
            continue
        out.append(VisualMesh(v[pairs[:, 0]], faces, t[pairs[:, 1]] if has_uv else None, mat))
    return out


def _transform(points: np.ndarray, origin_matrix: np.ndarray, scale) -> np.ndarray:
    p = points * np.asarray(scale, dtype=np.float64)
    return p @ origin_matrix[:3, :3].T + origin_matrix[:3, 3]


def link_visual_meshes(urdf_dir: str | Path, refs) -> list[VisualMesh]:
    """Load a link's visual `MeshRef`s, place them in the link frame and merge by material.

    Args:
      urdf_dir: folder the URDF mesh filenames are relative to.
      refs: sequence of `urdf.MeshRef`.
    Returns:
      one `VisualMesh` per distinct `Material`, in first-seen order.
    Raises:
      MeshError: a referenced file is missing or malformed.
    """
    merged: dict[Material, list[VisualMesh]] = {}
    for ref in refs:
        for m in load_obj(Path(urdf_dir) / ref.filename):
            m.vertices = _transform(m.vertices, ref.origin.matrix(), ref.scale)
            merged.setdefault(m.material, []).append(m)
    out = []
    for mat, ms in merged.items():
        offs = np.cumsum([0] + [len(m.vertices) for m in ms])[:-1]
        v = np.concatenate([m.vertices for m in ms])
        f = np.concatenate([m.faces + o for m, o in zip(ms, offs, strict=False)])
        uv = np.concatenate([m.uv for m in ms]) if mat.texture is not None else None
        out.append(VisualMesh(v, f, uv, mat))
    return out


def link_collision_pieces(urdf_dir: str | Path, refs) -> list[trimesh.Trimesh]:
    """Load a link's collision `MeshRef`s as trimesh pieces in the link frame (one per file).

    Raises:
      MeshError: a file is missing/malformed, or every piece is degenerate (zero area).
    """
    pieces = []
    for ref in refs:
        path = Path(urdf_dir) / ref.filename
        parts = load_obj(path)
        if not parts:
            continue
        offs = np.cumsum([0] + [len(m.vertices) for m in parts])[:-1]
        v = _transform(np.concatenate([m.vertices for m in parts]), ref.origin.matrix(), ref.scale)
        f = np.concatenate([m.faces + o for m, o in zip(parts, offs, strict=False)])
        mesh = trimesh.Trimesh(v, f, process=True)
        if len(mesh.faces) and mesh.area > 1e-12:
            pieces.append(mesh)
    if refs and not pieces:
        raise MeshError(
            f"all collision meshes are empty or zero-area: {[r.filename for r in refs]} "
            f"in {urdf_dir}"
        )
    return pieces


# ---------------------------------------------------------------------------------------------
# Convex hulls


def _hull(points: np.ndarray, min_thickness: float) -> trimesh.Trimesh | None:
    """Convex hull of `points` [N, 3]; flat sets are thickened along their normal."""
    points = np.unique(np.round(points, 9), axis=0)
    if len(points) < 3:
        return None
    centre = points.mean(0)
    _, s, vt = np.linalg.svd(points - centre, full_matrices=False)
    if s[0] < 1e-9:
        return None
    if len(s) < 3 or s[2] / max(s[0], 1e-12) < 1e-6 or _extent(points, vt[2]) < min_thickness:
        normal = vt[2] if len(vt) > 2 else np.cross(vt[0], vt[1])
        if np.linalg.norm(np.cross(vt[0], vt[1])) < 1e-9:
            return None
        half = 0.5 * min_thickness * normal
        points = np.concatenate([points + half, points - half])
    try:
        h = trimesh.convex.convex_hull(points, qhull_options="QbB Pp QJ")
    except Exception:
        return None
    if h.volume <= 0 or not np.isfinite(h.volume):
        return None
    return h


def _extent(points: np.ndarray, direction: np.ndarray) -> float:
    d = points @ direction
    return float(d.max() - d.min())


def cap_vertices(hull: trimesh.Trimesh, max_vertices: int) -> trimesh.Trimesh:
    """Reduce a convex hull to at most `max_vertices` vertices (farthest-point subset, re-hull).

    The result is inside the original hull; extreme points along the box axes are kept first.
    """
    v = np.asarray(hull.vertices)
    if len(v) <= max_vertices:
        return hull
    out = trimesh.convex.convex_hull(convex.farthest_subset(v, max_vertices))
    # qhull may keep all chosen points; guard against coplanar extras pushing it over.
    return out if len(out.vertices) <= max_vertices else cap_vertices(out, max_vertices - 1)


def _merge_parts(hulls: list[trimesh.Trimesh], max_hulls: int, min_thickness) -> list:
    """Greedily merge hulls (least bounding-box growth first) until <= max_hulls remain."""
    groups = [np.asarray(h.vertices) for h in hulls]
    while len(groups) > max_hulls:
        lo = np.array([g.min(0) for g in groups])
        hi = np.array([g.max(0) for g in groups])
        vol = np.prod(hi - lo, axis=1)
        ulo = np.minimum(lo[:, None], lo[None])
        uhi = np.maximum(hi[:, None], hi[None])
        cost = np.prod(uhi - ulo, axis=-1) - vol[:, None] - vol[None]
        np.fill_diagonal(cost, np.inf)
        i, j = np.unravel_index(int(np.argmin(cost)), cost.shape)
        merged = np.concatenate([groups[i], groups[j]])
        groups = [g for k, g in enumerate(groups) if k not in (i, j)] + [merged]
    out = [_hull(g, min_thickness) for g in groups]
    return [h for h in out if h is not None]


def _coacd(mesh: trimesh.Trimesh, cfg: HullConfig, cache_dir=None) -> list[np.ndarray]:
    """CoACD pieces (vertex arrays) of `mesh`, cached as `<cache_dir>/coacd_<sha1>.npz`.

    The key holds only the mesh and the CoACD settings, so changing `max_hulls` (the merge
    target) reuses every cached CoACD split.
    """
    path = None
    if cache_dir is not None:
        h = hashlib.sha1(cfg.coacd_key().encode())
        h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
        path = Path(cache_dir) / f"coacd_{h.hexdigest()}.npz"
        if path.is_file():
            try:
                with np.load(path) as z:
                    return [z[f"v{k}"] for k in range(int(z["n"]))]
            except Exception:
                pass  # corrupt entry: recompute
    import coacd  # lazy: only needed when a piece is concave

    coacd.set_log_level("error")
    parts = coacd.run_coacd(
        coacd.Mesh(np.asarray(mesh.vertices), np.asarray(mesh.faces)),
        threshold=cfg.coacd_threshold,
        max_convex_hull=cfg.coacd_max_hulls,
        preprocess_mode=cfg.coacd_preprocess_mode,
        preprocess_resolution=cfg.coacd_preprocess_resolution,
        resolution=cfg.coacd_resolution,
        mcts_iterations=cfg.coacd_mcts_iterations,
        max_ch_vertex=cfg.max_hull_vertices,
        seed=0,
    )
    out = [np.asarray(v, dtype=np.float64) for v, _ in parts]
    if path is not None:
        arrays = {"n": np.array(len(out))} | {f"v{k}": v for k, v in enumerate(out)}
        _save_npz(path, arrays)
    return out


def _save_npz(path: Path, arrays: dict) -> None:
    """Write an .npz atomically (temp file in the same folder, then os.replace)."""
    fileio.write_npz(path, arrays)


def decompose(pieces: list[trimesh.Trimesh], cfg: HullConfig, cache_dir=None) -> list:
    """Convex decomposition of one link's collision pieces.

    Args:
      pieces: link-frame trimesh pieces (from `link_collision_pieces`).
      cfg: `HullConfig`.
      cache_dir: where CoACD splits are cached (None: no cache).
    Returns:
      convex hulls (trimesh), each with <= cfg.max_hull_vertices vertices, at most
      cfg.max_hulls of them, slivers dropped; [] if `pieces` is empty.
    """
    if not pieces:
        return []
    if cfg.method == "parts":
        hulls = [_hull(np.asarray(p.vertices), cfg.min_thickness) for p in pieces]
        hulls = _merge_parts([h for h in hulls if h is not None], cfg.max_hulls, cfg.min_thickness)
    elif cfg.method == "hybrid":
        hulls = []
        for p in pieces:
            h = _hull(np.asarray(p.vertices), cfg.min_thickness)
            if h is None:
                continue
            if _concavity(h, p) > cfg.concave_tol:
                split = [_hull(v, cfg.min_thickness) for v in _coacd(p, cfg, cache_dir)]
                split = [s for s in split if s is not None]
                hulls.extend(split if split else [h])
            else:
                hulls.append(h)
        hulls = _merge_parts(hulls, cfg.max_hulls, cfg.min_thickness)
    elif cfg.method == "coacd":
        mesh = trimesh.util.concatenate(pieces)
        hulls = [_hull(v, cfg.min_thickness) for v in _coacd(mesh, cfg, cache_dir)]
        hulls = [h for h in hulls if h is not None]
        if not hulls:  # CoACD can fail on degenerate (flat) input: fall back to part hulls
            hulls = _merge_parts(
                [
                    h
                    for h in (_hull(np.asarray(p.vertices), cfg.min_thickness) for p in pieces)
                    if h is not None
                ],
                cfg.max_hulls,
                cfg.min_thickness,
            )
        if len(hulls) > cfg.max_hulls:
            hulls = _merge_parts(hulls, cfg.max_hulls, cfg.min_thickness)
    else:
        raise ValueError(f"unknown hull method {cfg.method!r} (use 'hybrid', 'coacd' or 'parts')")
    hulls = [cap_vertices(h, cfg.max_hull_vertices) for h in hulls]
    if hulls:
        vmax = max(h.volume for h in hulls)
        hulls = [h for h in hulls if h.volume >= cfg.sliver_volume_frac * vmax]
    return hulls


def _concavity(hull: trimesh.Trimesh, piece: trimesh.Trimesh, n: int = 1000) -> float:
    """p90 distance (m) from samples of `hull`'s surface to samples of `piece`'s surface."""
    from scipy.spatial import cKDTree  # lazy

    ref = sample_surface(np.asarray(piece.vertices), np.asarray(piece.faces), 4 * n, seed=3)
    pts = sample_surface(np.asarray(hull.vertices), np.asarray(hull.faces), n, seed=4)
    return float(np.percentile(cKDTree(ref).query(pts)[0], 90))


def mesh_hash(pieces: list[trimesh.Trimesh], cfg: HullConfig) -> str:
    """SHA-1 of the pieces' vertices/faces and the config (the decomposition cache key)."""
    h = hashlib.sha1(cfg.key().encode())
    for p in pieces:
        h.update(np.ascontiguousarray(p.vertices, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(p.faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def decompose_cached(pieces, cfg: HullConfig, cache_dir: str | Path | None):
    """`decompose` with an on-disk cache `<cache_dir>/<mesh_hash>.npz` (None = no cache).

    Returns:
      (hulls, cache_hit: bool).
    """
    if cache_dir is None or not pieces:
        return decompose(pieces, cfg, cache_dir), False
    cache_dir = Path(cache_dir)
    path = cache_dir / f"{mesh_hash(pieces, cfg)}.npz"
    if path.is_file():
        try:
            with np.load(path) as z:
                n = int(z["n"])
                return [
                    trimesh.Trimesh(z[f"v{k}"], z[f"f{k}"], process=False) for k in range(n)
                ], True
        except Exception:
            pass  # corrupt cache entry: recompute and overwrite
    hulls = decompose(pieces, cfg, cache_dir)
    arrays = {"n": np.array(len(hulls))}
    for k, h in enumerate(hulls):
        arrays[f"v{k}"], arrays[f"f{k}"] = np.asarray(h.vertices), np.asarray(h.faces)
    _save_npz(path, arrays)
    return hulls, False


# ---------------------------------------------------------------------------------------------
# Quality measures


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """Area-weighted uniform surface samples [n, 3] of a triangle mesh."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(faces), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)
    a, b, c = tri[idx, 0], tri[idx, 1], tri[idx, 2]
    return (1 - s)[:, None] * a + (s * (1 - r2))[:, None] * b + (s * r2)[:, None] * c


def distance_to_hulls(
    points: np.ndarray, hulls: list[trimesh.Trimesh], n_hull_samples: int = 20000
):
    """Distance [N] of `points` [N, 3] to the union of convex `hulls` (0 inside any hull).

    Outside points get the distance to the nearest of dense hull-surface samples (an upper bound
    of the true distance, tight to the sample spacing).
    """
    from scipy.spatial import cKDTree  # lazy

    points = np.asarray(points, dtype=np.float64)
    if not hulls:
        return np.full(len(points), np.inf)
    inside = np.zeros(len(points), dtype=bool)
    for h in hulls:
        n, o = np.asarray(h.face_normals), np.asarray(h.triangles[:, 0])
        d = points @ n.T - np.sum(n * o, axis=1)[None]
        inside |= (d <= 1e-6).all(axis=1)
    area = np.array([h.area for h in hulls])
    counts = np.maximum(50, (n_hull_samples * area / area.sum()).astype(int))
    samples = np.concatenate(
        [
            sample_surface(np.asarray(h.vertices), np.asarray(h.faces), k, seed=i)
            for i, (h, k) in enumerate(zip(hulls, counts, strict=False))
        ]
    )
    dist, _ = cKDTree(samples).query(points)
    dist[inside] = 0.0
    return dist


def overfill(hulls: list[trimesh.Trimesh], pieces: list[trimesh.Trimesh], n: int = 5000):
    """Distance [n] from hull-surface samples to the source surface (how much hulls over-cover).

    Large values mean hulls fill cavities (e.g. a cabinet's interior) or bridge gaps.
    """
    from scipy.spatial import cKDTree  # lazy

    src = trimesh.util.concatenate(pieces)
    ref = sample_surface(np.asarray(src.vertices), np.asarray(src.faces), 40000, seed=1)
    mesh = trimesh.util.concatenate(hulls)
    pts = sample_surface(np.asarray(mesh.vertices), np.asarray(mesh.faces), n, seed=2)
    return cKDTree(ref).query(pts)[0]
