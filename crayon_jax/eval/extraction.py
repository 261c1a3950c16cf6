"""Prompt extraction round trip on renders (``experiments.extract_eval``): views, GT-style poses
drawn at levels (a)-(d), read back by ``extract.extract_prompt`` and scored.

For each render (one random protocol camera and object state per view) ``sample_poses`` draws
poses on visible pixels of the target link: P from the depth map, z = -n + U(-0.05, 0.05)^3 with
n the depth-map normal, y uniform perpendicular to z, M the joint's opening (pull) or closing
(push) direction at P (PROTOCOL.md §4; the one copy of each piece is in ``geometry``). Strokes
the image does not show are counted as "not found" (never guessed).
"""

from __future__ import annotations

import jax
import numpy as np

from crayon_jax import constants, geometry
from crayon_jax.constants import LEVELS, STROKES
from crayon_jax.prompts import draw, extract
from crayon_jax.sim import partnet
from crayon_jax.sim.render import SceneRenderer
from crayon_jax.types import Pose, tree_index


def render_views(assets_root, ids, views_per_object: int, seed: int):
    """Renders views of objects: list of dicts with rgb, depth, segmentation mask, camera, ...

    Each view: one movable joint, its object state mid-way in [lower, lower + 0.5 range], one
    ``geometry.sample_camera`` camera. ``target`` is the mask of the target link (MuJoCo
    segmentation render).
    """
    rng = np.random.default_rng(seed)
    out = []
    for oid in ids:
        asset = partnet.load_asset(assets_root, oid)
        joint = asset.joints[rng.integers(len(asset.joints))]["name"]
        scene = partnet.object_scene(asset, joint)
        r = SceneRenderer(scene)
        try:
            m = scene.mj_model
            jid = int(np.where(m.jnt_qposadr == scene.target_qadr)[0][0])
            for v in range(views_per_object):
                lo, hi = scene.target_range
                q = m.qpos0[scene.obj_qadr].copy()
                k = list(scene.obj_qadr).index(scene.target_qadr)
                q[k] = lo + rng.uniform(0, 0.5) * (hi - lo)
                key = jax.random.PRNGKey(int(rng.integers(2 ** 31)))
                cam = geometry.sample_camera(key, scene.scale)
                rgb, depth, geom = r.render_geoms(q, cam)
                body = r.bodies_of(geom)
                target = np.isin(body, np.asarray(scene.target_bodies)) & (geom >= 0)
                obj = (geom >= 0) & ~np.asarray(scene.geom_is_hand)[np.maximum(geom, 0)]
                out.append(dict(oid=oid, joint=joint, rgb=rgb, depth=depth, target=target,
                                obj=obj, camera=cam, axis=r.data.xaxis[jid].copy(),
                                anchor=r.data.xanchor[jid].copy(),
                                slide=scene.target_type == "slide", view=v))
        finally:
            r.close()
    return out


def sample_poses(view: dict, n: int, rng: np.random.Generator):
    """``n`` GT-style world poses on visible target-link pixels of a view (module docstring).

    Returns:
      Pose with leaves ``[n, 3]`` (numpy), or None if the target link is not visible.
    """
    cam = view["camera"]
    K = np.asarray(cam.K)
    mask = view["target"] & np.isfinite(view["depth"]) & (view["depth"] > 0)
    pix = np.argwhere(mask)
    if len(pix) == 0:
        return None
    pick = pix[rng.integers(len(pix), size=n)]
    sub = rng.uniform(0, 1, (n, 2))
    rc = pick + sub
    depth = view["depth"][pick[:, 0], pick[:, 1]]
    normals_cam, _ = geometry.surface_normals(geometry.depth_points(view["depth"], K), 0.0)
    P = np.asarray(geometry.unproject(rc, depth, cam))
    nrm = np.asarray(geometry.dirs_cam_to_world(normals_cam[pick[:, 0], pick[:, 1]], cam))
    z = geometry.approach_axis(nrm, rng.uniform(-0.05, 0.05, (n, 3)))
    y = geometry.perpendicular(rng.normal(size=(n, 3)), z)
    sign = np.where(rng.random(n) < 0.5, 1.0, -1.0)[:, None]
    axis = view["axis"] / np.linalg.norm(view["axis"])
    mdir = geometry.move_direction(axis, view["anchor"], P, view["slide"], sign)
    return Pose(contact=P, up=z, forward=y, move_dir=mdir)


def draw_hand_style(rgb: np.ndarray, prompt, level: str, rng: np.random.Generator):
    """Hand-drawn-style crayons: per-stroke width in [3.5, 7], each colour channel jittered by
    up to +-20 (one offset per element), strokes starting 0-4 px away from the contact along
    their direction (so they need not touch the dot), dot radius 3 or 4.

    Returns:
      ``[H, W, 3]`` uint8.
    """
    elements = len(constants.LEVEL_STROKES[level])
    img = np.ascontiguousarray(np.asarray(rgb).copy())
    c = np.asarray(prompt.contact_px, np.float64)

    def jitter(col):
        return tuple(int(np.clip(v + rng.integers(-20, 21), 0, 255)) for v in col)

    r = int(rng.integers(3, 5))
    rr, cc = np.mgrid[:img.shape[0], :img.shape[1]]
    r0, c0 = np.floor(c).astype(int)
    img[(rr - r0) ** 2 + (cc - c0) ** 2 <= r * r] = jitter(constants.COLORS["contact"])
    for i, name in enumerate(STROKES[:elements]):
        off = np.asarray(getattr(prompt, f"{name}_px"), np.float64)
        n = np.linalg.norm(off)
        if n < 1e-9:
            continue
        gap = rng.uniform(0, min(4.0, 0.5 * n))
        u = off / n
        draw.draw_stroke(img, c + gap * u, off - gap * u, jitter(constants.COLORS[name]),
                              float(rng.uniform(3.5, 7.0)))
        del i
    return img


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two 2D vectors (deg)."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / max(na * nb, 1e-12), -1, 1))))


def round_trip(views, n_prompts: int, seed: int, hand: bool = False, levels=LEVELS):
    """Draws and extracts ``n_prompts`` prompts spread over the views, at each level.

    Returns:
      list of per-(prompt, level) records: contact error, per-stroke found flag, direction
      error, drawn length, and the error message if extraction raised.
    """
    rng = np.random.default_rng(seed)
    per_view = int(np.ceil(n_prompts / len(views)))
    records = []
    done = 0
    for view in views:
        if done >= n_prompts:
            break
        poses = sample_poses(view, 4 * per_view, rng)
        if poses is None:
            continue
        prs = jax.tree_util.tree_map(np.asarray, draw.prompt_from_pose(poses, view["camera"]))
        ok = np.asarray(prs.valid).all(-1)
        taken = 0
        for i in np.where(ok)[0]:
            if taken >= per_view or done >= n_prompts:
                break
            taken += 1
            done += 1
            p = tree_index(prs, int(i))
            for level in levels:
                img = (draw_hand_style(view["rgb"], p, level, rng) if hand
                       else draw.draw_prompt(view["rgb"], p, level))
                rec = dict(oid=view["oid"], view=view["view"], prompt=done - 1, level=level)
                try:
                    e, rep = extract.extract_prompt(img)
                except extract.PromptExtractionError as err:
                    rec["error"] = f"{type(err).__name__}: {err}"
                    records.append(rec)
                    continue
                rec["contact_err"] = float(np.linalg.norm(np.asarray(e.contact_px)
                                                          - np.asarray(p.contact_px)))
                rec["level_read"] = rep.level
                for j, name in enumerate(STROKES, start=1):
                    drawn = name in constants.LEVEL_STROKES[level]
                    found = bool(np.asarray(e.valid)[j])
                    true = np.asarray(getattr(p, f"{name}_px"))
                    rec[f"{name}_drawn"] = drawn
                    rec[f"{name}_found"] = found
                    rec[f"{name}_len"] = float(np.linalg.norm(true))
                    if drawn and found:
                        rec[f"{name}_err"] = angle_deg(np.asarray(getattr(e, f"{name}_px")),
                                                       true)
                records.append(rec)
    return records


def summarize(records) -> dict:
    """Per-level and pooled statistics of ``round_trip`` records."""
    out = {}
    for level in (*LEVELS, "all"):
        rs = [r for r in records if level in ("all", r["level"])]
        if not rs:
            continue
        errs = [r for r in rs if "error" in r]
        ce = np.array([r["contact_err"] for r in rs if "contact_err" in r])
        de = np.array([r[f"{s}_err"] for r in rs for s in STROKES if f"{s}_err" in r])
        drawn = sum(r.get(f"{s}_drawn", False) for r in rs for s in STROKES)
        found = sum(r.get(f"{s}_found", False) and r.get(f"{s}_drawn", False)
                    for r in rs for s in STROKES)
        false_pos = sum(r.get(f"{s}_found", False) and not r.get(f"{s}_drawn", False)
                        for r in rs for s in STROKES)
        row = dict(n=len(rs), raised=len(errs),
                   contact_p50=float(np.median(ce)) if len(ce) else None,
                   contact_p95=float(np.percentile(ce, 95)) if len(ce) else None,
                   contact_max=float(ce.max()) if len(ce) else None,
                   strokes_drawn=int(drawn), strokes_found=int(found),
                   strokes_false_positive=int(false_pos))
        if len(de):
            row.update(dir_p50=float(np.median(de)), dir_p95=float(np.percentile(de, 95)),
                       dir_max=float(de.max()))
        for s in STROKES:
            e = np.array([r[f"{s}_err"] for r in rs if f"{s}_err" in r])
            if len(e):
                row[f"{s}_p50"], row[f"{s}_p95"] = float(np.median(e)), float(
                    np.percentile(e, 95))
        out[level] = row
    return out
