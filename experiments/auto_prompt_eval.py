"""Trains and evaluates the automatic-prompt scorer (prompts/auto.py) on renders.

  crayon-jax auto-prompt-eval     # ~2 min on 2 CPU cores (python -m experiments.auto_prompt_eval)

Data: ``eval.extraction.render_views`` of converted objects and GT-style poses on the target link
(``eval.extraction.sample_poses``: z = -n + noise, y random perpendicular to z, M from the joint).
Features use only the depth map and the target-part mask at the sampled contact; targets are
the candidates nearest the exact prompt directions. Objects are split train / held-out by id.
Reported per stroke on held-out objects: median angle error of the top-scored candidate,
share within one candidate step (11.25 deg), against a uniformly random candidate and (for
red) the analytic "image direction of the observed normal" rule.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from experiments import _cli


def build(views, per_view: int, seed: int):
    import jax

    from crayon_jax.eval.extraction import sample_poses
    from crayon_jax.prompts import auto, draw

    rng = np.random.default_rng(seed)
    feats, offs, oids = [], {s: [] for s in auto.STROKES}, []
    for v in views:
        poses = sample_poses(v, per_view, rng)
        if poses is None:
            continue
        pr = jax.tree_util.tree_map(np.asarray, draw.prompt_from_pose(poses, v["camera"]))
        K = np.asarray(v["camera"].K)
        for i in range(per_view):
            if not pr.valid[i].all():
                continue
            feats.append(auto.candidate_features(v["depth"], K, v["target"], pr.contact_px[i]))
            for s in auto.STROKES:
                offs[s].append(getattr(pr, f"{s}_px")[i])
            oids.append(v["oid"])
    return np.stack(feats), {s: np.stack(o) for s, o in offs.items()}, np.array(oids)


def save_scorer(path, params: dict, meta: dict) -> None:
    """The trained scorer as an ``.npz`` (``auto.scorer_to_arrays``), written atomically."""
    from crayon_jax import fileio
    from crayon_jax.prompts import auto

    fileio.write_npz(path, auto.scorer_to_arrays(params, meta))


def load_scorer(path) -> tuple[dict, dict]:
    """``(params, meta)`` of a scorer written by ``--save``.

    Raises:
      FileNotFoundError: no such file; ValueError: not a scorer file.
    """
    from crayon_jax.prompts import auto

    with np.load(path) as f:
        return auto.scorer_from_arrays(f, str(path))


def main(argv=None) -> None:
    ap = _cli.Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default="mjcf_assets", help="converted objects' folder")
    _cli.add_list(ap, "--train-ids", ["7221", "40147", "100243", "103498"],
                  help="objects the scorer is trained on")
    _cli.add_list(ap, "--test-ids", ["8877", "11178"], help="held-out objects it is scored on")
    ap.add_argument("--views", type=int, default=8, help="renders per object")
    ap.add_argument("--per-view", type=int, default=40, help="sampled poses per render")
    ap.add_argument("--seed", type=int, default=0, help="views, poses and scorer init")
    ap.add_argument("--out", default=None, help="write the summary JSON here")
    ap.add_argument("--save", default=None,
                    help="write the trained scorer here (.npz) for the eval policy auto:<vla>; "
                    "every --train-ids object must then be of the train split")
    args = ap.parse_args(argv)
    for flag, path in (("--out", args.out), ("--save", args.save)):
        if path:
            _cli.check_writable(Path(path).parent, flag)
    _cli.check_assets(args.assets, args.train_ids + args.test_ids, "--train-ids/--test-ids")
    if args.save:
        from crayon_jax.data import splits
        from crayon_jax.sim import partnet

        bad = [i for i in args.train_ids
               if splits.split_of(i, partnet.load_asset(args.assets, i).category) != "train"]
        if bad:
            _cli.fail(f"--save: --train-ids {bad} are not train-split objects; a scorer "
                      "used in evaluation must not see test objects")
    import jax

    from crayon_jax.eval.extraction import render_views
    from crayon_jax.prompts import auto

    ids = args.train_ids + args.test_ids
    views = render_views(args.assets, ids, args.views, args.seed)
    feats, offs, oids = build(views, args.per_view, args.seed + 1)
    train = np.isin(oids, args.train_ids)
    tgt = {s: auto.nearest_candidate(o) for s, o in offs.items()}
    params, hist = auto.train_scorer(
        jax.random.PRNGKey(args.seed), feats[train], {s: t[train] for s, t in tgt.items()},
        {s: np.ones(train.sum(), bool) for s in auto.STROKES})
    d = auto.candidate_directions()
    rng = np.random.default_rng(args.seed + 2)
    summ = dict(n_train=int(train.sum()), n_test=int((~train).sum()), loss=hist)
    for s in auto.STROKES:
        o = offs[s][~train]
        ou = o / np.linalg.norm(o, axis=1, keepdims=True)
        pick = np.asarray(jax.numpy.argmax(auto.score(params[s], feats[~train]), -1))

        def err(idx, ou=ou):
            return np.degrees(np.arccos(np.clip(np.sum(d[idx] * ou, 1), -1, 1)))

        e_model = err(pick)
        e_rand = err(rng.integers(0, auto.N_CANDIDATES, len(ou)))
        row = dict(model_median=float(np.median(e_model)),
                   model_within_step=float(np.mean(e_model <= 11.25)),
                   random_median=float(np.median(e_rand)),
                   random_within_step=float(np.mean(e_rand <= 11.25)))
        if s == "up":
            # feature 4 is cos(d, image normal): argmax = the normal's image direction
            e_rule = err(np.argmax(feats[~train][:, :, 4], -1))
            row.update(rule_median=float(np.median(e_rule)),
                       rule_within_step=float(np.mean(e_rule <= 11.25)))
        summ[s] = row
    print(json.dumps(summ, indent=1))
    if args.save:
        save_scorer(args.save, params, dict(train_ids=args.train_ids, views=args.views,
                                            per_view=args.per_view, seed=args.seed,
                                            held_out=summ))
    if args.out:
        from crayon_jax import fileio

        fileio.write_json(args.out, summ)


if __name__ == "__main__":
    main()
