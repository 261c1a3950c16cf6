"""Pre-contact standoff study: which start rule lets validated GT candidates run (issue 16).

  python benchmarks/standoff.py --ids 11700,7236,45146,7263,10040,100015 --out benchmarks/raw/x.json

For every (object, joint) scene of the ids, the eval trial set's scene job (``quick`` config:
8 views x 16 GT candidates on the target link's visible mask) is rendered once and the same
candidates are run on the native backend under the collection rule with: the protocol start
(hand at P - 0.15 z), the hand 0.20 / 0.25 m off, the ``collection_clear`` preset (fingertips
8 cm off P), and all hulls (no contact-pair budget) at 0.15 and at the clear start. Prints and
writes reason counts per variant and scene, and which hand / object geoms penetrate at t = 0
under the protocol start.
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import datetime
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments._cli import git_hash  # noqa: E402
from experiments._env import setup_gl  # noqa: E402

setup_gl()


def _penetrating(scene, trials, sim) -> collections.Counter:
    import jax
    import mujoco
    import numpy as np

    from crayon_jax.sim import plan as trial_plan

    m = scene.mj_model
    d = mujoco.MjData(m)
    plans = jax.vmap(lambda t: trial_plan.make_plan(scene, sim, t))(trials)
    q0 = np.asarray(jax.vmap(lambda p: trial_plan.initial_qpos(scene, p))(plans))
    name = lambda g: mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
    pairs = collections.Counter()
    for q in q0:
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        for c in d.contact[:d.ncon]:
            if c.dist < -sim.start_penetration_tol:
                pairs[f"{name(c.geom1)} x {name(c.geom2)}"] += 1
    return pairs


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ids", default="11700,7236,45146,7263,10040,100015")
    p.add_argument("--assets", default="mjcf_assets")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    import numpy as np

    from crayon_jax.constants import REASONS
    from crayon_jax.data import generate
    from crayon_jax.eval import trialset as ts
    from crayon_jax.sim import config, native, partnet
    from crayon_jax.sim.config import Preset, SimConfig

    cfg = ts.get_config("quick", objects=tuple(a.ids.split(",")), candidates_per_view=16,
                        views_per_scene=8)
    coll = config.get_preset("collection").success
    variants = {"pre0.15 (protocol)": (False, SimConfig()),
                "pre0.20": (False, SimConfig(pre_contact=0.20)),
                "pre0.25": (False, SimConfig(pre_contact=0.25)),
                "collection_clear": (False, config.get_preset("collection_clear").sim),
                "all hulls pre0.15": (True, SimConfig(max_link_hulls=0, max_parent_hulls=0)),
                "all hulls clear": (True, SimConfig(max_link_hulls=0, max_parent_hulls=0,
                                                    pre_clearance=0.08))}
    total = {k: collections.Counter() for k in variants}
    scenes = []
    for job in ts.plan_groups(cfg, a.assets):
        prep = generate.prepare_job(job, cfg.data_config(job.split), a.assets)
        if prep.trials is None:
            continue
        n = len(prep.cand_view)
        allh = None
        row = dict(object=job.object_id, category=job.category, joint=job.joint,
                   candidates=n, reasons={})
        for name, (all_hulls, sim) in variants.items():
            sc = prep.scene
            if all_hulls:
                allh = allh or partnet.object_scene(
                    partnet.load_asset(a.assets, job.object_id), job.joint,
                    scale=prep.scene.scale, sim=dataclasses.replace(sim, pre_clearance=None))
                sc = allh
            out = native.make_native_rollout_fn(sc, Preset(name, sim, coll))(prep.trials)
            c = collections.Counter(REASONS[int(r)] for r in np.asarray(out.reason)[:n])
            total[name].update(c)
            row["reasons"][name] = dict(c)
        row["penetrating_at_start_protocol"] = dict(
            _penetrating(prep.scene, prep.trials, SimConfig()).most_common(8))
        print(json.dumps(row), flush=True)
        scenes.append(row)
    summary = {k: dict(v, success=v["ok"] / max(1, sum(v.values()))) for k, v in total.items()}
    commit = git_hash()
    res = dict(date=datetime.date.today().isoformat(), device=f"cpu-{os.cpu_count()}core",
               commit=commit, command=" ".join(sys.argv), scenes=scenes, total=summary)
    Path(a.out).write_text(json.dumps(res, indent=1) + "\n")
    for k, v in summary.items():
        print(f"{k:22s} success {v['success']:.3f}  start_in_collision "
              f"{v.get('start_in_collision', 0)}  no_motion {v.get('no_motion', 0)}")


if __name__ == "__main__":
    main()
