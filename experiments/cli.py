"""crayon-jax: one command for every job (crayon-jax SUBCOMMAND --help for each one).

    crayon-jax demo                                   # the README's main job (Table 1, CPU)
    crayon-jax gen-data --config debug64 --out runs/data_debug64
    crayon-jax train --config debug --data runs/data_debug64 --set steps=50
    crayon-jax eval --trialset debug --policy oracle,geometric,random

Each subcommand is the ``main`` of an ``experiments`` module (still runnable as
``python -m experiments.<module>``; ``crayon-eval`` and the other old commands are aliases).
"""

from __future__ import annotations

import importlib
import sys

from crayon_jax.names import did_you_mean
from experiments import _cli
from experiments._env import setup_gl

# name -> (module, one line); the order is the order of a job (convert objects, label GT,
# make data, train, evaluate, ...).
COMMANDS = {
    "convert": ("convert_assets", "PartNet-Mobility URDF -> MJCF objects (mjcf_assets/)"),
    "gt": ("gt_partnet", "ground-truth trials on every converted object's joints"),
    "gt-tasks": ("gt_tasks", "GT of the rotate and pull-then-push tasks"),
    "gen-data": ("gen_data", "generate (or resume) a training dataset from a named config"),
    "train": ("train", "train a named config on a dataset (resumes from its checkpoint)"),
    "eval": ("eval", "closed-loop evaluation of policies: the paper's Table 1"),
    "eval-report": ("eval_report", "Table 1 of a sweep folder from its records (cut short too)"),
    "eval-tasks": ("task_eval", "closed-loop tasks: pull, let go, grasp, push; or rotate"),
    "studies": ("studies", "the paper's studies (levels, losses, noise, gripper, auto)"),
    "actionability": ("actionability", "per-pixel GT success map of one object"),
    "web": ("prompt_web", "draw crayon prompts on renders in the browser"),
    "bench": ("sweep", "batched GT / random trial sweep on the fixtures (no data needed)"),
    "demo": ("quickstart", "the main job: Table 1 in miniature on the CPU"),
    # research measurements behind RESULTS.md / BENCHMARKS.md numbers
    "extract-eval": ("extract_eval", "prompt extraction round trip on renders (errors, found)"),
    "auto-prompt-eval": ("auto_prompt_eval", "train and score the automatic-prompt scorer"),
    "answer-baselines": ("answer_baselines", "answer accuracy of prompt-only predictors"),
    "mjx-cost": ("mjx_cost", "MJX compile and step cost per converted object"),
    "hull-check": ("hull_check", "collision-hull face normals: MJX's vs sim/mjx_patch.py"),
}


def usage() -> str:
    """The top-level help text."""
    width = max(map(len, COMMANDS))
    lines = [f"  {name:{width}s}  {desc}" for name, (_, desc) in COMMANDS.items()]
    return ("usage: crayon-jax SUBCOMMAND [flags]   (crayon-jax SUBCOMMAND --help)\n\n"
            + "One command for every job of crayon_jax.\n\nsubcommands:\n"
            + "\n".join(lines) + "\n\nConfig fields are overridden with --set FIELD=VALUE "
            "(train, gen-data, eval); lists are comma lists (--ids 7221,40147).")


def main(argv=None) -> int:
    """Runs ``crayon-jax SUBCOMMAND ARGS``; returns the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in COMMANDS:
        _cli.PROG = "crayon-jax"
        _cli.fail(f"unknown subcommand {name!r}{did_you_mean(name, COMMANDS)}; "
                  f"one of: {', '.join(COMMANDS)} (crayon-jax --help)")
    return run(name, rest, f"crayon-jax {name}")


def run(name: str, argv: list[str], prog: str) -> int:
    """Runs subcommand ``name`` with ``argv``, its help and errors naming ``prog``."""
    setup_gl()  # before anything imports mujoco
    _cli.PROG = prog
    mod = importlib.import_module(f"experiments.{COMMANDS[name][0]}")
    rc = mod.main(argv)
    return rc if isinstance(rc, int) else 0


def alias(name: str, prog: str):
    """The ``main`` of an old command (``crayon-eval`` runs ``crayon-jax eval``)."""
    return lambda: run(name, sys.argv[1:], prog)


convert = alias("convert", "crayon-convert")
gen_data = alias("gen-data", "crayon-gen-data")
eval_ = alias("eval", "crayon-eval")
actionability = alias("actionability", "crayon-actionability")
sweep = alias("bench", "crayon-sweep")

if __name__ == "__main__":
    sys.exit(main())
