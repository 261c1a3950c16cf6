"""The README's main job: the paper's Table 1 experiment in miniature on a 2-core CPU.

  crayon-jax demo                       # ~10 min after set-up (first run)
  crayon-jax demo --no-vla              # baselines only (~4 min)
  crayon-jax demo --vla runs/train_cpu  # judge an existing checkpoint

(``python -m experiments.quickstart`` is the same command.)

1. Converts a handful of shared objects (``QUICK_IDS``: test-seen and unseen categories, and
   ``TRAIN_IDS`` for the policy's data) from ``--dataset`` into ``--assets`` unless already
   there (cached: a rerun converts nothing).
2. Builds the ``quick`` eval trial set over ``QUICK_IDS`` (validated, perturbation-robust GT
   poses; stored in ``runs/quickstart/trialset``).
3. The VLA row: ``--vla DIR`` judges that checkpoint; without it the command trains one itself
   (the ``cpu`` model and train config, capped at ``--train-minutes``, on a small dataset of
   ``TRAIN_IDS``; kept in ``runs/quickstart/vla``, so a rerun reuses it); ``--no-vla`` skips it.
4. Evaluates oracle, geometric, random (and the VLA) in closed loop at level (d) and prints
   the Table-1-shaped tables (``strict_clear``, ``strict``, ``reference``), written with plots,
   the answer grid and rollout strips to ``runs/quickstart/eval``.
Every step resumes: a killed run started again loses nothing finished.
"""

from __future__ import annotations

import time
from pathlib import Path

from experiments import _cli
from experiments._env import enable_compile_cache

# Seen test objects (Microwave, StorageFurniture) and unseen ones (Box, TrashCan) whose joints have
# validated, robust GT poses under the finger gripper; the train objects give the VLA's data.
QUICK_IDS = ("7236", "45146", "100141", "102155")
TRAIN_IDS = ("7221", "7128", "40147")


_fail = _cli.fail


def main(argv=None) -> None:
    p = _cli.Parser(description=__doc__.splitlines()[0])
    p.add_argument("--dataset", default="../shared/partnet_mobility",
                   help="PartNet-Mobility root (objects are converted from it when missing)")
    p.add_argument("--assets", default="mjcf_assets", help="converted objects")
    _cli.add_list(p, "--ids", QUICK_IDS, help="eval objects")
    _cli.add_list(p, "--train-ids", TRAIN_IDS, help="train-split objects for the VLA's data")
    p.add_argument("--vla", default=None, help="checkpoint folder to judge instead of training")
    p.add_argument("--no-vla", action="store_true", help="baselines only")
    p.add_argument("--train-minutes", type=float, default=4.0, help="wall-time cap of training")
    p.add_argument("--out", default="runs/quickstart", help="work folder")
    a = p.parse_args(argv)
    out = _cli.check_writable(a.out)
    _cli.check_writable(a.assets, flag="--assets")
    enable_compile_cache()
    t0 = time.perf_counter()
    ids, train_ids = list(a.ids), list(a.train_ids)
    need = [i for i in ids + ([] if (a.no_vla or a.vla) else train_ids)
            if not (Path(a.assets) / i / "record.json").is_file()]
    if need:
        if not (Path(a.dataset) / "index.json").is_file():
            _fail(f"objects {need} are not converted in {a.assets} and --dataset {a.dataset} "
                  "is not a PartNet-Mobility root (no index.json); pass --dataset")
        from crayon_jax.assets import convert

        print(f"[1/4] converting {need} into {a.assets} ...", flush=True)
        convert.convert_dataset(a.dataset, a.assets, ids=need, workers=1, progress=False)
    vla = a.vla
    if not a.no_vla and vla is None:
        vla = str(out / "vla")
        _train_vla(a, train_ids, out)
    from experiments import eval as eval_cli

    policies = "oracle,geometric,random" + ("" if a.no_vla else f",vla:{vla}")
    print("[3/4] trial set + [4/4] closed-loop evaluation ...", flush=True)
    eval_cli.main(["--trialset", "quick", "--ids", ",".join(ids), "--assets", a.assets,
                   "--trialset-dir", str(out / "trialset"), "--policy", policies,
                   "--level", "d", "--out", str(out / "eval"), "--no-progress"])
    print(f"\nquickstart done in {(time.perf_counter() - t0) / 60:.1f} min; tables: "
          f"{out / 'eval'}/table_strict_clear.md")


def _train_vla(a, train_ids: list[str], out: Path) -> None:
    """A small dataset of ``train_ids`` and the ``cpu`` model trained on it (capped)."""
    from crayon_jax.data.config import get_config as data_config
    from crayon_jax.data.generate import generate
    from crayon_jax.train import loop
    from crayon_jax.train.config import get_config as train_config

    dcfg = data_config("cpu", objects=tuple(train_ids), views_per_job=16, rounds=1,
                       target_samples=0, workers=1)
    print(f"[2/4] VLA data from {train_ids} ...", flush=True)
    summary = generate(dcfg, out / "vla_data", a.assets, progress=False)
    print(f"      {summary['samples']} samples", flush=True)
    tcfg = train_config("cpu", max_minutes=a.train_minutes, val_every=0, val_samples=64)
    print(f"      training the cpu model for at most {a.train_minutes} min ...", flush=True)
    # the last train object is held out for the validation accuracy the run logs
    res, _ = loop.train(tcfg, out / "vla_data", out / "vla", val_ids=(train_ids[-1],))
    print(f"      {res.get('steps')} steps", flush=True)


if __name__ == "__main__":
    main()
