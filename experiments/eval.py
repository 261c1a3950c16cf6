"""Closed-loop evaluation of prompt-following policies: the paper's Table 1 in one command.

  crayon-eval --policy oracle,geometric,random --split seen,unseen --level d --out runs/eval
  crayon-eval --policy oracle,vla:runs/train_cpu --ids 7221,10040 --trialset quick
  crayon-eval --trialset debug --policy oracle,geometric,random    # fixtures, no assets needed

Builds (or reuses) the eval trial set (``--trialset``, stored in ``--trialset-dir``, default
``runs/trialset_<name>``), then evaluates every policy at every level on it under each preset,
resumable per scene group, and writes into ``--out``: ``table_<preset>.md`` (Table 1 layout with
trial counts and Wilson 95% intervals, the paper's averages beside ours), ``rows_<preset>.json``
and ``.csv``, ``reasons_<preset>.md``, ``categories_<preset>.png``, ``error_vs_success.png``,
``summary.json`` (timings, trial counts, device; ``sweeps.jsonl`` keeps every call's), an
answer grid (``grid.png``), one rollout per policy as a frame strip and a GIF
(``rollout_<policy>_<level>.png`` / ``.gif``) and the per-trial records under ``records/``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import time
from pathlib import Path

from crayon_jax import constants
from experiments import _cli
from experiments._env import enable_compile_cache, write_atomic

SPLIT_ALIASES = {"seen": "test_seen", "unseen": "test_unseen", "test_seen": "test_seen",
                 "test_unseen": "test_unseen", "train": "train"}
LEVELS = constants.LEVELS


_list = _cli.split_list
_fail = _cli.fail


def load_vla(ckpt_dir: str):
    """The trained VLA in a checkpoint folder (written by ``experiments.train``)."""
    from crayon_jax.train import checkpoint, loop

    if not Path(ckpt_dir).is_dir():
        _fail(f"checkpoint {ckpt_dir}: no such folder; train one with "
              "python -m experiments.train (or pass an existing folder)")
    try:
        return loop.load_checkpoint_model(ckpt_dir)
    except (FileNotFoundError, checkpoint.CheckpointError, ValueError, KeyError) as e:
        _fail(f"checkpoint {ckpt_dir}: {e}")


def _check_visual_prompt(spec: str, kind: str, ckpt_dir: str) -> None:
    """``no-prompt:`` needs a checkpoint trained on clean renders (``--config no_prompt``);
    the prompted kinds need one trained with crayons drawn."""
    from crayon_jax.train import checkpoint, loop

    if not Path(ckpt_dir).is_dir():
        return  # load_vla names the missing folder
    try:
        drawn = loop.trained_with_visual_prompt(ckpt_dir)
    except (FileNotFoundError, checkpoint.CheckpointError, ValueError, KeyError) as e:
        _fail(f"checkpoint {ckpt_dir}: {e}")
    if kind == "no-prompt" and drawn:
        _fail(f"--policy {spec}: {ckpt_dir} was trained with crayons drawn; no-prompt needs a "
              f"model trained without them (experiments.train --config no_prompt), or use "
              f"text-only:{ckpt_dir} for this model on clean renders")
    if kind not in ("no-prompt", "text-only") and not drawn:
        _fail(f"--policy {spec}: {ckpt_dir} was trained without visual prompts; evaluate it "
              f"as no-prompt:{ckpt_dir}")


def _check_folder_setting(out: Path, flag: str, value: str, default: str | None = None
                          ) -> None:
    """One value of ``--flag`` per sweep folder (records are keyed by policy and level only):
    the first call writes ``<flag>.txt``, a later call with another value is refused. A folder
    without the file counts as ``default`` (where given: folders older than the flag)."""
    path = out / f"{flag}.txt"
    have = path.read_text().strip() if path.is_file() else default
    if have is not None and have != value:
        _fail(f"--{flag} {value}: {out} holds a {have} sweep; pass another --out for the "
              f"{value} trials")
    if not path.is_file():
        write_atomic(path, (value + "\n").encode())


def _media(groups, recs, out: Path, assets, preset: str, gripper: str) -> None:
    """grid.png (sample answers with outcomes) and rollout_<policy>.png frame strips of one
    trial per policy (its first success, else its first failure)."""
    import cv2
    import numpy as np

    from crayon_jax.eval import harness
    from crayon_jax.types import Pose
    from experiments._plots import write_gif

    harness.sample_grid(groups, out, out / "grid.png", assets)
    by_key = {(g.object_id, g.joint): g for g in groups}
    done = set()
    for r in recs:
        name = f"{harness.slug(str(r['policy']))}_{r['level']}"
        succ = r.get(f"success_{preset}")
        if name in done or succ is None or not len(succ):
            continue
        ok = (r["pred_reason"] == 0) & np.all(np.isfinite(r["pred_pose"][:, 0]), axis=1)
        if not ok.any():
            continue
        i = int(np.argmax(succ & ok)) if (succ & ok).any() else int(np.argmax(ok))
        g = by_key.get((str(r["object_id"]), str(r["joint"])))
        if g is None:
            continue
        p = r["pred_pose"][i]
        pose = Pose(contact=p[0], up=p[1], forward=p[2], move_dir=p[3])
        strip = harness.trial_frames(g, i, pose, preset, assets, gripper=gripper, crop=224)
        cv2.imwrite(str(out / f"rollout_{name}.png"), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
        write_gif(strip, out / f"rollout_{name}.gif", frame_width=224)  # the same, as a video
        done.add(name)


def write_tables(recs: list[dict], out: Path, presets, header, suffix: str = "") -> None:
    """Per preset: ``table_<preset><suffix>.md`` (Table 1 layout under the line
    ``header(preset)``), ``reasons_*.md``, ``rows_*.json/csv`` and ``categories_*.png``, the
    text table printed; then ``error_vs_success<suffix>.png`` for the first preset."""
    from crayon_jax.eval import report

    for ps in presets:
        rows = report.table_rows(recs, ps)
        md = header(ps) + "\n\n" + report.markdown_table(rows) + "\n"
        write_atomic(out / f"table_{ps}{suffix}.md", md.encode())
        write_atomic(out / f"reasons_{ps}{suffix}.md",
                     (report.reasons_table(rows) + "\n").encode())
        report.write_json(rows, out / f"rows_{ps}{suffix}.json")
        report.write_csv(rows, out / f"rows_{ps}{suffix}.csv")
        report.plot_categories(rows, out / f"categories_{ps}{suffix}.png",
                               title=f"{ps} preset")
        print(f"\n== {ps} preset ==")
        print(report.text_table(rows))
    report.plot_error_success(recs, presets[0], out / f"error_vs_success{suffix}.png")


def parse_args(argv=None) -> argparse.Namespace:
    p = _cli.Parser(prog="crayon-eval", description="Closed-loop evaluation (Table 1 layout).")
    from crayon_jax.eval import harness, trialset
    from crayon_jax.sim import config as sim_config

    _cli.add_list(p, "--policy", ["oracle", "geometric", "random"],
                  help="oracle | oracle~D | geometric | random | "
                  "vla:<checkpoint dir> | text-only:<dir> | no-prompt:<dir> | auto:<dir> | "
                  "best-of-N:<dir> | noise-P:<policy>; NAME@LEVELS (e.g. geometric@d) runs "
                  "that policy at those levels only")
    _cli.add_config(p, trialset.CONFIGS, "shared", "trial-set config", flag="--trialset")
    _cli.add_set(p, "TrialSetConfig", "views_per_scene=2 n_perturb=4")
    p.add_argument("--trialset-dir", default=None,
                   help="trial-set folder (default runs/trialset_<name>[_<ids hash>])")
    _cli.add_list(p, "--split", ["seen", "unseen"], names=SPLIT_ALIASES, what="split")
    _cli.add_list(p, "--ids", help="object ids; default every converted object of the splits")
    _cli.add_list(p, "--only-ids", help="evaluate only these objects' groups of the trial set "
                  "(the set itself is unchanged)")
    p.add_argument("--views", type=int, default=None, help="override views per scene")
    p.add_argument("--trialset-workers", type=int, default=1,
                   help="processes building trial-set groups at once (native backend)")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects (crayon-convert)")
    _cli.add_list(p, "--level", ["d"], names=LEVELS, what="prompt level")
    _cli.add_list(p, "--preset", ["strict_clear", "strict", "reference"],
                  names=sorted(sim_config.PRESETS), what="scoring preset")
    _cli.add_choice(p, "--backend", ("auto", "mjx", "native"), "auto")
    _cli.add_choice(p, "--gripper", harness.GRIPPERS, "finger",
                    help="end effector of the rollouts (the trial set's GT poses are finger "
                    "poses); one gripper per --out folder")
    p.add_argument("--batch", type=int, default=64, help="rollout batch size")
    p.add_argument("--policy-batch", type=int, default=64,
                   help="VLA rows per policy call (a scene group's views are padded to a "
                   "multiple of it; one decoder compile per size)")
    _cli.add_choice(p, "--decoder", ("jump", "stepwise"), "jump",
                    help="VLA decoding: jump-forward chunks, or one token a lax.scan step "
                    "(the same greedy answers; compiles ~3x faster, runs ~1.5x slower on a "
                    "CPU: for cold GPU starts; best-of-N encodes each prompt once for its N "
                    "candidates); one per --out folder")
    p.add_argument("--extract-workers", type=int, default=0,
                   help="processes geometric reads the drawn prompts in (0: the sweep's own; "
                   "the same answers either way)")
    p.add_argument("--no-pipeline", action="store_true",
                   help="finish each scene group (its read-ahead rows, rollouts and records) "
                   "before beginning the next, instead of beginning the next one first (the "
                   "same records; for timing)")
    p.add_argument("--no-read-ahead", action="store_true",
                   help="with --extract-workers: read a group's images when geometric's row "
                   "comes, not while the other rows are answered (the same answers; for timing)")
    p.add_argument("--unseen-first", action="store_true",
                   help="evaluate the unseen groups before the seen ones (a sweep cut short "
                   "still has both columns; records and results do not depend on the order)")
    p.add_argument("--sim-threads", type=int, default=0,
                   help="native rollout threads of this process (0: all the host's cores; "
                   "the same outcomes, any count)")
    p.add_argument("--compile-workers", type=int, default=-1,
                   help="threads building and compiling the next scenes ahead (-1: 6 for mjx, "
                   "0 for native)")
    p.add_argument("--seed", type=int, default=0, help="policy PRNG seed")
    p.add_argument("--out", default="runs/eval", help="sweep output folder")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--score-with", default="",
                   help="vla:<checkpoint dir>: score every simulated answer of the sweep with "
                   "this VLA's log-likelihood and report its AUC for success per category")
    p.add_argument("--auto-scorer", default="runs/auto_scorer.npz",
                   help="the automatic-prompt scorer auto:<dir> policies use (make it with "
                   "python -m experiments.auto_prompt_eval --save FILE)")
    p.add_argument("--no-media", action="store_true",
                   help="skip the image grid and rollout frame strips")
    p.add_argument("--shard", default="0/1",
                   help="I/N: evaluate only the trial-set groups with index %% N == I (one "
                        "share per host or process; copy the hosts' records/ into one --out "
                        "and rerun there for the whole table: nothing runs twice)")
    p.add_argument("--claim-dir", default=None,
                   help="processes of one sweep on one host share the groups as a queue "
                   "instead of --shard's fixed split: each takes the next group (largest "
                   "first, after the unseen ones with --unseen-first) that none has claimed, "
                   "by creating a file in this folder; use a fresh folder per launch")
    return p.parse_args(argv)


def parse_shard(text: str) -> tuple[int, int]:
    """``--shard I/N`` as ``(I, N)``; SystemExit (one line, code 2) unless 0 <= I < N."""
    i, _, n = text.partition("/")
    try:
        i, n = int(i), int(n)
    except ValueError:
        i, n = -1, 0
    if not 0 <= i < n:
        _fail(f"--shard {text!r}: use I/N with 0 <= I < N, e.g. 0/2 and 1/2 on two hosts")
    return i, n


def main(argv=None) -> None:
    a = parse_args(argv)
    shard, n_shards = parse_shard(a.shard)
    enable_compile_cache()
    from crayon_jax.eval import harness, report, trialset
    from crayon_jax.eval import policies as pol
    from crayon_jax.eval.sweep import resolve_backend
    from crayon_jax.prompts import extract
    from crayon_jax.sim import config as sim_config

    specs, policy_levels = [], {}
    for item in _list(a.policy):
        name, _, lv = item.partition("@")
        specs.append(name)
        if lv:
            if any(c not in LEVELS for c in lv):
                _fail(f"--policy {item!r}: levels after @ are letters of {''.join(LEVELS)}")
            policy_levels[name] = tuple(lv)
    levels = tuple(_list(a.level))
    presets = tuple(_list(a.preset))
    bad_lv = [lv for lv in levels if lv not in LEVELS]
    if bad_lv or not levels:
        _fail(f"--level {a.level!r}: use a comma list of {', '.join(LEVELS)}")
    for ps in presets:
        try:
            sim_config.get_preset(ps)
        except KeyError as e:
            _fail(f"--preset: {e.args[0]}")
    splits = []
    for s in _list(a.split):
        if s not in SPLIT_ALIASES:
            _fail(f"--split {s!r}: use seen, unseen or train")
        splits.append(SPLIT_ALIASES[s])
    ids = tuple(_list(a.ids))
    over = dict(splits=tuple(splits))
    if ids:
        over["objects"] = ids
    if a.views:
        over["views_per_scene"] = a.views
    sets = _cli.overrides(trialset.TrialSetConfig, a.set, "trial-set config")
    with _cli.user_errors("--trialset/--set"):
        cfg = trialset.get_config(a.trialset, **{**over, **sets})
        if cfg.source == "fixtures":
            cfg = trialset.get_config(a.trialset, **{**{k: v for k, v in over.items()
                                                        if k == "views_per_scene"}, **sets})
    if cfg.source != "fixtures" and not Path(a.assets).is_dir():
        _fail(f"--assets {a.assets}: no such folder; convert objects first "
              "(crayon-jax convert ../shared/partnet_mobility --out mjcf_assets)")
    claim = None
    if a.claim_dir:  # made now: a folder that cannot be made fails before any compute
        try:
            claim = harness.claim_files(a.claim_dir)
        except OSError as e:
            _fail(f"--claim-dir {a.claim_dir}: cannot make it ({e.strerror}); give a writable "
                  "folder")
    model_kinds = {}  # spec -> model kind, for the model-backed specs
    for spec in specs:  # fail fast on names, before any compute
        try:
            ms = pol.model_spec(spec)
            if ms is None:
                pol.make_policy(spec)
        except ValueError as e:
            _fail(f"--policy: {e}")
        if ms is not None:
            model_kinds[spec] = ms[0]
            _check_visual_prompt(spec, *ms)
    out = _cli.check_writable(a.out)
    _check_folder_setting(out, "gripper", a.gripper)
    # folders from before --decoder decoded jump-forward
    _check_folder_setting(out, "decoder", a.decoder,
                          "jump" if (out / "records").is_dir() else None)
    tag = "_" + hashlib.sha1(",".join(ids + tuple(splits)).encode()).hexdigest()[:8] if (
        ids or cfg.source == "partnet") else ""
    ts_dir = Path(a.trialset_dir or f"runs/trialset_{cfg.name}{tag}")
    _cli.check_writable(ts_dir, flag="--trialset-dir")
    scorer = None
    if "auto" in model_kinds.values():
        from experiments.auto_prompt_eval import load_scorer

        try:
            scorer = load_scorer(a.auto_scorer)[0]
        except FileNotFoundError:
            _fail(f"--auto-scorer {a.auto_scorer}: no such file; train one with python -m "
                  f"experiments.auto_prompt_eval --save {a.auto_scorer}")
        except ValueError as e:
            _fail(f"--auto-scorer: {e}")
    if a.batch < 1 or a.policy_batch < 1:
        _fail(f"--batch {a.batch} / --policy-batch {a.policy_batch}: use sizes >= 1")
    backend = resolve_backend(a.backend)
    device = sim_config.device_name()
    # the rate counts from here; device and backend name the folder's runs even when a call is
    # cut before its summary.json (a study's --report-only reads them)
    harness.log_timing(out, dict(event="start", shard=a.shard, device=device, backend=backend))
    policies = {}
    for spec in specs:
        policies[spec] = pol.make_policy(spec, load_model=load_vla, batch_size=a.policy_batch,
                                         auto_scorer=scorer, extract_workers=a.extract_workers,
                                         stepwise=a.decoder == "stepwise",
                                         read_ahead=not a.no_read_ahead)
    if "geometric" in specs:  # its workers import while we set up
        extract.single_thread_opencv()  # this process's reads (--extract-workers 0) too
        pol.start_extract_pool(a.extract_workers)
    t0 = time.perf_counter()
    try:
        ts_summary = trialset.build(cfg, ts_dir, a.assets if cfg.source == "partnet" else None,
                                    progress=not a.no_progress, workers=a.trialset_workers)
    except ValueError as e:
        _fail(str(e))
    t_ts = time.perf_counter() - t0
    groups = trialset.load(ts_dir)
    only = set(_list(a.only_ids))
    if only:
        missing = only - {g.object_id for g in groups}
        if missing:
            _fail(f"--only-ids: {sorted(missing)} not in trial set {ts_dir}")
        groups = [g for g in groups if g.object_id in only]
    if claim is not None:  # a shared queue: every process sees every group
        groups = harness.largest_first(groups)
    else:
        groups = [g for g in groups if g.index % n_shards == shard]
    if a.unseen_first:
        groups = harness.unseen_first(groups)
    stats = harness.run(groups, policies, levels=levels, presets=presets, out_dir=out,
                        assets_root=a.assets, backend=backend, batch_size=a.batch, seed=a.seed,
                        progress=not a.no_progress, policy_levels=policy_levels,
                        gripper=a.gripper, claim=claim, pipeline=not a.no_pipeline,
                        sim_threads=a.sim_threads or None,
                        compile_workers=(a.compile_workers if a.compile_workers >= 0
                                         else 6 if backend == "mjx" else 0))
    # The tables cover every record of the sweep folder: calls that add policies or levels to
    # the same --out (on the same trial set) extend one table.
    recs = harness.load_records(out)
    write_tables(recs, out, presets, lambda ps: (
        f"Preset `{ps}`, backend {backend}, trial set `{cfg.name}` ({ts_dir}), "
        f"{ts_summary['trials']} trials per (policy, level), device {device}."))
    if not a.no_media:
        _media(groups, recs, out, a.assets, presets[0], a.gripper)
    if a.score_with:
        if not a.score_with.startswith("vla:"):
            _fail(f"--score-with {a.score_with!r}: use vla:<checkpoint dir>")
        scorer = pol.make_vla_scorer(load_vla(a.score_with[4:]))
        srows = harness.score_candidates(groups, out, scorer, level=levels[-1],
                                         preset=presets[0], assets_root=a.assets)
        table = report.auc_rows(srows)
        write_atomic(out / f"scores_{presets[0]}.json", json.dumps(
            dict(scorer=a.score_with, level=levels[-1], preset=presets[0], auc=table,
                 candidates=srows), indent=1).encode())
        lines = ["| column | candidates | successes | AUC |", "|---|---|---|---|"]
        lines += [f"| {r['column']} | {r['n']} | {r['successes']} | {r['auc']:.3f} |"
                  for r in table]
        write_atomic(out / f"scores_{presets[0]}.md", ("\n".join(lines) + "\n").encode())
        print("\n" + "\n".join(lines))
    summary = dict(args=vars(a), device=device, backend=backend, trialset=str(ts_dir),
                   trialset_summary=ts_summary, trialset_s=round(t_ts, 2),
                   sweep=stats.__dict__, trials_per_s=(stats.trials_run / stats.wall_s
                                                       if stats.trials_run else None),
                   # compile separated: the main loop's time minus its waits for compiles
                   trials_per_s_excl_compile=(
                       stats.trials_run / (stats.wall_s - stats.wait_s)
                       if stats.trials_run and stats.wall_s > stats.wait_s else None),
                   # every call and shard of this folder (harness.timing_summary)
                   folder_timing=harness.timing_summary(harness.read_timings(out)))
    write_atomic(out / "summary.json", json.dumps(summary, indent=1, default=str).encode())
    with open(out / "sweeps.jsonl", "a") as f:  # every call's summary (summary.json: the last)
        f.write(json.dumps(summary, default=str) + "\n")
    print(f"\nwrote {out}/table_*.md, rows_*.json/csv, plots and records; "
          f"{stats.trials_run} trials run in {stats.wall_s:.0f} s "
          f"(render {stats.render_s:.0f} s, policy {stats.policy_s:.0f} s, "
          f"sim {stats.sim_s:.0f} s, waiting for compiles {stats.wait_s:.0f} s); "
          f"trial set {t_ts:.0f} s")


if __name__ == "__main__":
    main()
