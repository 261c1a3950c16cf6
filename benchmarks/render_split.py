"""Where a sweep group's render time goes: the renderer's set-up against the views (issue 16).

The eval harness renders each scene group with one ``SceneRenderer`` (``harness.render_group``):
a GL context and the scene's meshes and textures first, then rgb, depth and segmentation per
view. A sweep's ``timings.jsonl`` has only the sum (``render_s``). This times the two parts
per group, the scene build apart, on the groups of a trial set.

Usage (from the repository root; MUJOCO_GL=egl as in .ci/run):
  python benchmarks/render_split.py --trialset-dir .trialset_large --assets mjcf_assets \
      --groups 8 --out benchmarks/raw/<folder>/render_split.jsonl
On the fixture trial set (``crayon-jax eval --trialset debug --trialset-dir .trialset_debug``,
no assets needed) add ``--repeat 25`` to draw its 8 views 25 times each. ``--ab`` times
MuJoCo's three render modes (the code before the two-pass ``render_all``) beside each draw.
Prints one line per group and the totals; --out writes them as JSON lines (the last line the
totals) after every group, so a killed run keeps what it timed.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np


def time_group(group, assets: str, repeat: int = 1, ab: bool = False) -> dict:
    """Seconds of one group: ``scene_s`` (build), ``setup_s`` (SceneRenderer), ``views_s``
    (every view's rgb, depth and segmentation by ``render_all``, each view drawn ``repeat``
    times), ``close_s``, and the per-view median. With ``ab`` each draw is also made by
    ``render_all_mujoco_modes`` (MuJoCo's three modes, the code before the two-pass render),
    the two in turn, which goes first alternating: ``views_mujoco_modes_s`` and its median."""
    from crayon_jax.eval import harness
    from crayon_jax.sim.render import SceneRenderer
    from crayon_jax.types import Camera

    t0 = time.perf_counter()
    scene = harness.scene_of(group, assets)
    t1 = time.perf_counter()
    r = SceneRenderer(scene)
    t2 = time.perf_counter()
    gl = r.gl_info()
    views = [(np.asarray(group.trials.object_qpos[i]),
              Camera(K=np.asarray(group.trials.camera.K[i]),
                     world_from_cam=np.asarray(group.trials.camera.world_from_cam[i])))
             for i in range(group.n)]
    ways = {"views_s": r.render_all}
    first = None
    if ab:
        ways["views_mujoco_modes_s"] = r.render_all_mujoco_modes
        # the renderer's first draw uploads textures and builds shaders (~0.1 s on Mesa): made
        # here, untimed by either way, so neither way's sum holds it
        tf = time.perf_counter()
        r.render_all(*views[0])
        first = time.perf_counter() - tf
    per_view = {k: [] for k in ways}
    for q, cam in views:
        for j in range(repeat):
            for k in (list(ways) if j % 2 == 0 else list(ways)[::-1]):
                tv = time.perf_counter()
                ways[k](q, cam)
                per_view[k].append(time.perf_counter() - tv)
    t3 = time.perf_counter()
    r.close()
    t4 = time.perf_counter()
    row = dict(group=group.index, object_id=group.object_id, views=group.n * repeat,
               scene_s=t1 - t0, setup_s=t2 - t1, close_s=t4 - t3, gl=gl,
               **({"first_draw_s": first} if ab else {}))
    for k, v in per_view.items():
        row[k] = float(np.sum(v))
        row[k.replace("views", "view_median")] = float(np.median(v)) if v else None
    if not ab:
        row["views_s"] = t3 - t2  # the whole loop, as before
    return row


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trialset-dir", required=True, help="a built trial set folder")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects")
    p.add_argument("--groups", type=int, default=8, help="time the first N groups with views")
    p.add_argument("--repeat", type=int, default=1,
                   help="draw each view this many times (a small set such as debug's)")
    p.add_argument("--ab", action="store_true",
                   help="time MuJoCo's three render modes (the old render_all) beside each view")
    p.add_argument("--out", help="JSON lines of the groups and the totals")
    a = p.parse_args(argv)
    from crayon_jax.eval import trialset

    try:
        groups = trialset.load(a.trialset_dir)
    except FileNotFoundError as e:
        raise SystemExit(f"render_split: --trialset-dir: {e}") from None
    partnet = any(g.source == "partnet" for g in groups)
    if partnet and not Path(a.assets).is_dir():
        raise SystemExit(f"render_split: --assets {a.assets}: no such folder; convert objects "
                         "first (crayon-jax convert ../shared/partnet_mobility --out mjcf_assets)")
    # the first N groups with views whose object is under --assets (a GPU call may carry one
    # test split's objects only); fixture groups (the debug set) need no assets
    groups = [g for g in groups if g.n > 0 and (g.source != "partnet"
                                               or (Path(a.assets) / g.object_id).is_dir())]
    groups = groups[:a.groups]
    if not groups:
        raise SystemExit(f"render_split: no group of {a.trialset_dir} has its object under "
                         f"--assets {a.assets}; convert or unpack those objects first")
    out = Path(a.out) if a.out else None
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text("")
    rows = []
    for g in groups:
        row = time_group(g, a.assets, a.repeat, a.ab)
        rows.append(row)
        print(json.dumps({k: round(v, 4) if isinstance(v, float) else v
                          for k, v in row.items()}), flush=True)
        if out:
            with open(out, "a") as f:
                f.write(json.dumps(row) + "\n")
    keys = ("scene_s", "setup_s", "views_s", "close_s") + (
        ("views_mujoco_modes_s",) if a.ab else ())
    tot = {k: sum(r[k] for r in rows) for k in keys}
    views = sum(r["views"] for r in rows)
    total = dict(totals=True, groups=len(rows), views=views, **tot,
                 view_s_mean=tot["views_s"] / views if views else None,
                 **({"view_mujoco_modes_s_mean": tot["views_mujoco_modes_s"] / views}
                    if a.ab and views else {}),
                 setup_share=tot["setup_s"] / (tot["setup_s"] + tot["views_s"])
                 if rows else None, mujoco_gl=os.environ.get("MUJOCO_GL"),
                 gl=rows[0]["gl"] if rows else None,
                 egl_vendor_files=os.environ.get("__EGL_VENDOR_LIBRARY_FILENAMES"))
    print(json.dumps(total))
    if out:
        with open(out, "a") as f:
            f.write(json.dumps(total) + "\n")


if __name__ == "__main__":
    main()
