"""Ground-truth trials on every converted PartNet-Mobility object's movable joints.

  crayon-jax gt --assets mjcf_assets --trials 64 --out runs/gt_partnet
  crayon-jax gt --ids 7221,40147 --trials 16 --out runs/gt_two

Per joint and mode (suction, finger grasp): ``--trials`` surface-sampled GT trials (object
state settled first; contact on the movable link facing the camera, z = -normal + noise,
M = opening/closing direction, mixed pull/push), strict preset, native backend. A joint
"succeeds" when at least one of its GT trials succeeds (labelling by search, PROTOCOL.md §4);
the success rate is reported too.
Writes ``<out>/gt_partnet.json``, the per-category table with Wilson intervals
(``gt_partnet.md``, printed) and its plot (``gt_partnet.png``). Resumable: finished
objects are kept while the settings that made them (``<out>/gt_partnet.settings.json``:
trials, seed, contact-pair budget) are the same; other settings recompute every object,
``--force`` recomputes the requested ones (a cached error included), and an object that had
no usable record is tried again on every run. A failure is isolated per (object, joint,
mode): that row gets ``error`` (the text names object, joint and, for a hull no repair
saves, the hull) and the object's other joints still run; rows also carry the scene's
``hull_repairs``. The samplers compile once per batch size for the whole sweep
(``partnet.surface_trials``).
"""

from __future__ import annotations

import json
import pathlib
from collections import defaultdict

from experiments import _cli
from experiments._env import write_atomic

SETTINGS_NAME = "gt_partnet.settings.json"


def main(argv=None) -> None:
    p = _cli.Parser(description="GT trials on converted PartNet objects")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects")
    p.add_argument("--trials", type=int, default=64, help="GT trials per (joint, mode)")
    _cli.add_list(p, "--ids", help="subset of objects (default: every converted object)")
    p.add_argument("--out", default="runs/gt_partnet", help="output folder")
    p.add_argument("--seed", type=int, default=0, help="sampling seed")
    p.add_argument("--force", action="store_true",
                   help="recompute the requested objects (cached results and errors)")
    p.add_argument("--link-hulls", type=int, default=None,
                   help="contact-pair budget: hulls per target-link body (default: preset's)")
    p.add_argument("--parent-hulls", type=int, default=None,
                   help="hulls per parent-link body, palm pairs (default: preset's)")
    a = p.parse_args(argv)
    _cli.check_dir(a.assets, "--assets", "convert objects first (crayon-jax convert "
                   "../shared/partnet_mobility --out mjcf_assets)")
    out_dir = _cli.check_writable(a.out)

    import jax
    import numpy as np
    from tqdm import tqdm

    from crayon_jax.constants import REASONS
    from crayon_jax.eval.metrics import wilson_interval
    from crayon_jax.sim import config, native, partnet

    out_path = out_dir / "gt_partnet.json"
    ids = a.ids or partnet.list_assets(a.assets)
    done = _cached(out_dir, dict(trials=a.trials, seed=a.seed, link_hulls=a.link_hulls,
                                 parent_hulls=a.parent_hulls))
    for oid in ids:  # recomputed: forced, or the object had no usable record last time
        if a.force or "error" in done.get(oid, {}):
            done.pop(oid, None)
    proto = config.get_preset("strict")
    budget = {k: v for k, v in (("max_link_hulls", a.link_hulls),
                                ("max_parent_hulls", a.parent_hulls)) if v is not None}
    proto = proto.with_sim(**budget)
    for oid in tqdm(ids, desc="objects"):
        if oid in done:
            continue
        try:
            asset = partnet.load_asset(a.assets, oid)
        except (FileNotFoundError, ValueError) as e:  # no usable record: the object is out
            done[oid] = dict(category="?", error=f"{type(e).__name__}: {e}")
            write_atomic(out_path, json.dumps(done, indent=1).encode())
            continue
        rows = []
        for j in asset.joints:
            for mode in ("suction", "grasp"):
                row = dict(joint=j["name"], type=j["type"], mode=mode,
                           label=(j.get("semantic") or {}).get("label"))
                try:  # one bad (object, joint) is recorded with its reason, not fatal
                    sc = partnet.object_scene(asset, j["name"], sim=proto.sim,
                                              suction=mode == "suction")
                    smp = partnet.link_surface_samples(sc, seed=a.seed)
                    key = jax.random.PRNGKey(a.seed + int(oid) % 100003)
                    tr = partnet.surface_trials(key, sc, smp, a.trials)
                    out = native.make_native_rollout_fn(sc, proto)(tr)
                except Exception as e:  # noqa: BLE001 - the text names object, joint, hull
                    msg = str(e)
                    if oid not in msg:
                        msg = f"object {oid} joint {j['name']!r} ({mode}): {msg}"
                    rows.append(row | dict(error=f"{type(e).__name__}: {msg}"))
                    continue
                reasons = [REASONS[i] for i in np.asarray(out.reason)]
                rows.append(row | dict(pairs=sc.n_pairs, hull_repairs=list(sc.hull_repairs),
                                       rate=float(np.mean(out.success)),
                                       any=bool(np.any(out.success)),
                                       reasons={r: reasons.count(r) for r in set(reasons)}))
        done[oid] = dict(category=asset.category, joints=rows)
        write_atomic(out_path, json.dumps(done, indent=1).encode())

    per_cat = defaultdict(lambda: [0, 0, 0])  # joints, any-success (either mode), suction rate
    for rec in done.values():
        if "error" in rec:
            continue
        joints = defaultdict(list)
        for r in rec["joints"]:
            if "error" not in r:
                joints[r["joint"]].append(r)
        for rs in joints.values():
            c = per_cat[rec["category"]]
            c[0] += 1
            c[1] += any(r["any"] for r in rs)
            c[2] += max(r["rate"] for r in rs)
    rows = sorted(per_cat.items())
    if rows:
        rows.append(("all", [sum(v[i] for _, v in rows) for i in range(3)]))
    ci = {cat: wilson_interval(k, n) for cat, (n, k, _) in rows}
    lines = ["| category | joints | succeed | 95% CI | mean best rate |", "|---|---|---|---|---|"]
    lines += [f"| {cat} | {n} | {k / n:.2f} | {ci[cat][0]:.2f}-{ci[cat][1]:.2f} | {r / n:.2f} |"
              for cat, (n, k, r) in rows]
    print("\n".join(lines))
    write_atomic(out_dir / "gt_partnet.md", (
        f"GT trials ({a.trials} per joint and mode, strict preset, native): a joint succeeds "
        "when any of its trials does.\n\n" + "\n".join(lines) + "\n").encode())
    if rows:
        from experiments._plots import rate_bars

        rate_bars([cat for cat, _ in rows], [k / n for _, (n, k, _) in rows],
                  [ci[cat][0] for cat, _ in rows], [ci[cat][1] for cat, _ in rows],
                  out_dir / "gt_partnet.png", f"joints with a GT success ({a.trials} trials "
                  "per joint and mode)", ylabel="share of joints (95% Wilson CI)")
    errors = {k: v["error"] for k, v in done.items() if "error" in v}
    print(f"objects: {len(done)}, errors: {len(errors)} {errors if errors else ''}")
    failed = [(k, r) for k, v in done.items() for r in v.get("joints", []) if "error" in r]
    print(f"failed (object, joint, mode) runs: {len(failed)}")
    for k, r in failed:
        print(f"  {k} {r['joint']} {r['mode']}: {r['error']}")


def _cached(out_dir: pathlib.Path, settings: dict) -> dict:
    """The finished objects of ``<out_dir>/gt_partnet.json`` if they were made with
    ``settings`` (else ``{}``, saying so); records ``settings`` as the file's."""
    out_path, set_path = out_dir / "gt_partnet.json", out_dir / SETTINGS_NAME
    done = json.loads(out_path.read_text()) if out_path.is_file() else {}
    old = json.loads(set_path.read_text()) if set_path.is_file() else None
    if done and old != settings:
        print(f"{out_path}: made with other settings ({old}); recomputing with {settings}")
        done = {}
    write_atomic(set_path, json.dumps(settings, indent=1).encode())
    return done


if __name__ == "__main__":
    main()
