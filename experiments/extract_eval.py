"""Prompt extraction round trip on renders of converted PartNet-Mobility objects.

  crayon-jax extract-eval                  # 1,000 prompts x 4 levels
  crayon-jax extract-eval --n 100 --hand   # hand-drawn-style strokes

(``python -m experiments.extract_eval`` is the same command.)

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

import datetime
import json
import pathlib
import time

from experiments import _cli

DEFAULT_IDS = ("7221", "40147", "100243", "103498", "8877", "11178")


def main(argv=None) -> None:
    ap = _cli.Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--assets", default="mjcf_assets", help="converted objects' folder")
    _cli.add_list(ap, "--ids", DEFAULT_IDS, help="objects rendered")
    ap.add_argument("--n", type=int, default=1000, help="prompts (each drawn at 4 levels)")
    ap.add_argument("--views", type=int, default=10, help="renders per object")
    ap.add_argument("--seed", type=int, default=0, help="views and prompts")
    ap.add_argument("--hand", action="store_true", help="hand-drawn-style strokes")
    ap.add_argument("--out", default="runs/extract_eval", help="folder for the records and "
                    "summary JSON")
    ap.add_argument("--results", default=None,
                    help="append extract_* metric lines to this results.jsonl")
    args = ap.parse_args(argv)
    _cli.check_writable(args.out)
    if args.results:
        _cli.check_writable(pathlib.Path(args.results).parent, "--results")
    _cli.check_assets(args.assets, args.ids)
    from crayon_jax.constants import LEVELS
    from crayon_jax.eval.extraction import render_views, round_trip, summarize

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
