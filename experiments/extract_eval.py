"""Prompt extraction round trip on renders of converted PartNet-Mobility objects.

  MUJOCO_GL=egl python -m experiments.extract_eval                  # 1,000 prompts x 4 levels
  MUJOCO_GL=egl python -m experiments.extract_eval --n 100 --hand   # hand-drawn-style strokes

For each render (one random protocol camera and object state per view) it samples prompts on
visible pixels of the target link: P from the depth map, z = -n + U(-0.05, 0.05)^3 with n the
depth-map normal, y uniform perpendicular to z, M the joint's opening (pull) or closing (push)
direction at P from the model (PROTOCOL.md §4). Each prompt is drawn at levels (a)-(d)
(``draw.draw_prompt``, or the hand-drawn-style variant below), read back with
``extract.extract_prompt`` and compared with ``draw.prompt_from_pose``'s exact numbers:
contact error (px) and the angle between the extracted and exact 2D directions (deg).

Strokes the image does not show (hidden under later crayons, or shorter than the dot) are
counted as "not found" (never guessed); the errors are over the strokes found, and the
found-rate is reported with them. Runtime of the default on 2 CPU cores: ~10 minutes.
"""

from __future__ import annotations

import argparse
import datetime
import json
import pathlib
import time

import numpy as np

DEFAULT_IDS = ("7221", "40147", "100243", "103498", "8877", "11178")
LEVELS = ("a", "b", "c", "d")
STROKES = ("up", "forward", "move")


def depth_normals(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Camera-frame unit normals ``[H, W, 3]`` from a metric depth map, facing the camera."""
    h, w = depth.shape
    rr, cc = np.mgrid[:h, :w] + 0.5
    x = (cc - K[0, 2]) / K[0, 0] * depth
    y = (rr - K[1, 2]) / K[1, 1] * depth
    p = np.stack([x, y, depth], -1)
    du = np.gradient(p, axis=1)
    dv = np.gradient(p, axis=0)
    n = np.cross(du, dv)
    n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
    flip = np.sum(n * p, -1, keepdims=True) > 0
    return np.where(flip, -n, n)


def render_views(assets_root, ids, views_per_object: int, seed: int):
    """Renders views of objects: list of dicts with rgb, depth, segmentation mask, camera, ...

    Each view: one movable joint, its object state mid-way in [lower, lower + 0.5 range], one
    ``geometry.sample_camera`` camera. ``target`` is the mask of the target link (MuJoCo
    segmentation render).
    """
    import jax
    import mujoco

    from crayon_jax import geometry
    from crayon_jax.sim import objects
    from crayon_jax.sim.render import SceneRenderer

    rng = np.random.default_rng(seed)
    out = []
    for oid in ids:
        asset = objects.load_asset(assets_root, oid)
        joint = asset.joints[rng.integers(len(asset.joints))]["name"]
        scene = objects.object_scene(asset, joint)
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
                rgb, depth = r.render(q, cam)
                rr = r.renderer
                rr.enable_segmentation_rendering()
                rr.update_scene(r.data, camera=r.cam_id)
                seg = rr.render().copy()
                rr.disable_segmentation_rendering()
                geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1)
                body = np.where(geom >= 0, m.geom_bodyid[np.maximum(geom, 0)], -1)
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
    from crayon_jax import geometry
    from crayon_jax.types import Pose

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
    nrm_cam = depth_normals(view["depth"], K)[pick[:, 0], pick[:, 1]]
    P = np.asarray(geometry.unproject(rc, depth, cam))
    nrm = np.asarray(geometry.dirs_cam_to_world(nrm_cam, cam))
    z = -nrm + rng.uniform(-0.05, 0.05, (n, 3))
    z /= np.linalg.norm(z, axis=1, keepdims=True)
    y = rng.normal(size=(n, 3))
    y -= np.sum(y * z, 1, keepdims=True) * z
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    sign = np.where(rng.random(n) < 0.5, 1.0, -1.0)[:, None]
    axis = view["axis"] / np.linalg.norm(view["axis"])
    if view["slide"]:
        mdir = np.broadcast_to(axis, (n, 3)).copy()
    else:
        mdir = np.cross(axis, P - view["anchor"])
    mdir = sign * mdir / np.maximum(np.linalg.norm(mdir, axis=1, keepdims=True), 1e-12)
    return Pose(contact=P, up=z, forward=y, move_dir=mdir)


def draw_hand_style(rgb: np.ndarray, prompt, level: str, rng: np.random.Generator):
    """Hand-drawn-style crayons: per-stroke width in [3.5, 7], each colour channel jittered by
    up to +-20 (one offset per element), strokes starting 0-4 px away from the contact along
    their direction (so they need not touch the dot), dot radius 3 or 4.

    Returns:
      ``[H, W, 3]`` uint8.
    """
    from crayon_jax import constants
    from crayon_jax.prompts import draw as draw_lib

    elements = {"a": 0, "b": 1, "c": 2, "d": 3}[level]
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
        draw_lib.draw_stroke(img, c + gap * u, off - gap * u, jitter(constants.COLORS[name]),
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
    import jax

    from crayon_jax.prompts import draw, extract
    from crayon_jax.types import tree_index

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
                n_el = LEVELS.index(level)
                for j, name in enumerate(STROKES, start=1):
                    drawn = j <= n_el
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


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default="mjcf_assets")
    ap.add_argument("--ids", nargs="*", default=list(DEFAULT_IDS))
    ap.add_argument("--n", type=int, default=1000, help="prompts (each drawn at 4 levels)")
    ap.add_argument("--views", type=int, default=10, help="renders per object")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hand", action="store_true", help="hand-drawn-style strokes")
    ap.add_argument("--out", default="runs/extract_eval")
    ap.add_argument("--results", default=None,
                    help="append extract_* metric lines to this results.jsonl")
    args = ap.parse_args(argv)
    t0 = time.time()
    views = render_views(args.assets, args.ids, args.views, args.seed)
    t1 = time.time()
    recs = round_trip(views, args.n, args.seed + 1, hand=args.hand)
    t2 = time.time()
    summ = summarize(recs)
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tag = "hand" if args.hand else "protocol"
    (out / f"records_{tag}.json").write_text(json.dumps(recs))
    (out / f"summary_{tag}.json").write_text(json.dumps(summ, indent=1))
    n_prompts = len({(r["prompt"]) for r in recs})
    print(f"{len(views)} views of {len(args.ids)} objects ({t1 - t0:.0f} s); {n_prompts} "
          f"prompts x {len(LEVELS)} levels extracted in {t2 - t1:.0f} s "
          f"({(t2 - t1) / max(len(recs), 1) * 1e3:.0f} ms each); strokes: {tag}")
    hdr = ("level", "n", "raised", "contact p50/p95/max px", "dir p50/p95/max deg",
           "found/drawn", "false+")
    print(" | ".join(hdr))
    for level, r in summ.items():
        d = (f"{r['dir_p50']:.2f} / {r['dir_p95']:.2f} / {r['dir_max']:.1f}"
             if "dir_p50" in r else "-")
        print(f"{level} | {r['n']} | {r['raised']} | {r['contact_p50']:.2f} / "
              f"{r['contact_p95']:.2f} / {r['contact_max']:.2f} | {d} | "
              f"{r['strokes_found']}/{r['strokes_drawn']} | {r['strokes_false_positive']}")
    if args.results:
        import sys

        cmd = "python -m experiments.extract_eval " + " ".join(
            sys.argv[1:] if argv is None else argv)
        date = datetime.date.today().isoformat()
        a = summ["all"]
        lines = [
            dict(metric="extract_contact_err_px_p95", value=round(a["contact_p95"], 4),
                 unit="px", device="cpu-2core", date=date, command=cmd,
                 notes=f"{tag} strokes, {n_prompts} prompts x 4 levels on {len(views)} renders "
                       f"of {len(args.ids)} shared objects; max {a['contact_max']:.3f}"),
            dict(metric="extract_dir_err_deg_p95", value=round(a["dir_p95"], 4), unit="deg",
                 device="cpu-2core", date=date, command=cmd,
                 notes=f"{tag} strokes, over strokes found ({a['strokes_found']}/"
                       f"{a['strokes_drawn']} drawn); median {a['dir_p50']:.3f}"),
        ]
        with open(args.results, "a") as f:
            for line in lines:
                f.write(json.dumps(line) + "\n")


if __name__ == "__main__":
    main()
