"""Hull face-normal check over converted objects: MJX's preprocessing vs ``sim/mjx_patch.py``.

  crayon-jax hull-check --assets mjcf_assets        # (python -m experiments.hull_check)

For every collision hull (group 3 mesh) of every converted object, the largest distance of a
hull vertex in front of one of its face planes (``mjx_patch.hull_face_violation``; 0 for a
valid convex hull with outward normals), once with MJX's ``mesh.convex`` and once with
``mjx_patch.convex_mesh``. A violation of more than a few mm means a face normal points the
wrong way, so MJX's separating-axis test can report a separation that is not there.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

from experiments import _cli


def main(argv=None) -> None:
    p = _cli.Parser(description=__doc__.splitlines()[0])
    p.add_argument("--assets", default="mjcf_assets", help="converted objects' folder")
    _cli.add_list(p, "--ids", help="subset of objects (default: every converted object)")
    p.add_argument("--tol", type=float, default=0.005, help="violation counted as bad (m)")
    p.add_argument("--out", default="", help="write the results JSON (file) here")
    a = p.parse_args(argv)
    _cli.check_dir(a.assets, "--assets", "convert objects with crayon-jax convert")
    if a.out:
        _cli.check_writable(Path(a.out).parent)

    import mujoco
    import numpy as np
    from mujoco.mjx._src import mesh as mjx_mesh

    from crayon_jax.sim import mjx_patch, partnet

    ids = _cli.check_assets(a.assets, a.ids) if a.ids else partnet.list_assets(a.assets)
    stock, ours, bad_objects = [], [], []
    for oid in ids:
        spec = partnet.load_asset(a.assets, oid).spec()
        for g in spec.geoms:  # collidable, so MuJoCo builds every hull's graph
            if g.group == 3:
                g.contype, g.conaffinity = 1, 1
        m = spec.compile()
        n_bad = 0
        for mid in sorted({int(m.geom_dataid[g]) for g in range(m.ngeom)
                           if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH
                           and m.geom_group[g] == 3}):
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                s = mjx_patch.hull_face_violation(mjx_mesh.convex(m, mid))
            o = mjx_patch.hull_face_violation(mjx_patch.convex_mesh(m, mid))
            stock.append(s)
            ours.append(o)
            n_bad += s > a.tol
        if n_bad:
            bad_objects.append(oid)
    stock, ours = np.array(stock), np.array(ours)
    res = dict(objects=len(ids), hulls=int(stock.size), tol_m=a.tol,
               mjx_bad_hulls=int(np.sum(stock > a.tol)), mjx_bad_objects=len(bad_objects),
               mjx_max_violation_m=float(stock.max()),
               fixed_bad_hulls=int(np.sum(ours > a.tol)),
               fixed_max_violation_m=float(ours.max()),
               fixed_p99_violation_m=float(np.percentile(ours, 99)))
    print(json.dumps(res))
    if a.out:
        with open(a.out, "w") as f:
            json.dump(dict(res, bad_object_ids=bad_objects), f, indent=1)


if __name__ == "__main__":
    main()
