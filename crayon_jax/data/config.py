"""Named data-generation configs (``debug`` for CI, ``paper`` ~10k samples, ``cpu``)."""

from __future__ import annotations

import dataclasses

from crayon_jax.data import splits
from crayon_jax.names import pick


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """How a dataset is generated (PROTOCOL.md §1, §4; collection preset of §3).

    Attributes:
      name: config name.
      source: ``fixtures`` (procedural cabinet/chest) or ``partnet`` (converted objects).
      objects: fixture names or object ids; empty = every converted object of ``split``.
      split: which split's objects to use (``train`` for training data).
      views_per_job: camera views (each with its own settled object state) per scene job.
      candidates_per_view: GT candidates (pixels on the target link's mask) per view.
      keep_per_view: at most this many successes kept per view (diversity of images).
      rounds: scene jobs per (object, joint); each job draws its own scale, so MJX compiles once
        per job.
      target_samples: stop once this many samples exist (0 = run every job).
      tasks: tasks drawn per view, uniformly.
      scale_range: object scale U(lo, hi) per job.
      approach_noise: z = -normal + U(-a, a)^3.
      settle_steps: steps (4 ms) each sampled object state settles before its image.
      preset: success preset validating the candidates.
      backend: ``auto`` | ``mjx`` | ``native``.
      workers: jobs run at once, each in its own spawned process (native rollouts then get
        ``cpu_count // workers`` threads each); 1 runs them in this process, 0 = one worker per
        CPU core.
      seed: root seed; job i uses fold_in(seed, i), so shards are reproducible one by one.
      doc: what it is for, how long it takes.
    """

    name: str
    source: str = "partnet"
    objects: tuple[str, ...] = ()
    split: str = "train"
    views_per_job: int = 48
    candidates_per_view: int = 32
    keep_per_view: int = 2
    rounds: int = 1
    target_samples: int = 0
    tasks: tuple[str, ...] = ("pull", "push")
    scale_range: tuple[float, float] = (0.7, 1.2)
    approach_noise: float = 0.05
    settle_steps: int = 500
    preset: str = "collection"
    backend: str = "auto"
    workers: int = 1
    seed: int = 0
    doc: str = ""


def interleaved_train_objects(table: dict[str, dict] | None = None) -> tuple[str, ...]:
    """Every ``train``-split object id, categories interleaved round-robin.

    Within a category objects follow the split file's hash order; then the k-th object of
    every category (categories sorted by name) comes before any category's (k+1)-th. Jobs are
    planned in this order (round-major), so a run stopped by ``target_samples`` has given
    every category its first objects: the per-category quota of the ``cpu`` config (a
    category with one train object is not starved behind Table's 15).

    Args:
      table: a split table (default: the committed ``splits_shared.json``).
    """
    table = splits.load_splits() if table is None else table
    by_cat: dict[str, list[str]] = {}
    for oid in sorted(table, key=splits.object_order):
        if table[oid]["split"] == "train":
            by_cat.setdefault(table[oid]["category"], []).append(str(oid))
    if not by_cat:
        return ()
    return tuple(ids[k] for k in range(max(map(len, by_cat.values())))
                 for _, ids in sorted(by_cat.items()) if k < len(ids))


CONFIGS = {
    "debug": DataConfig(
        name="debug", source="fixtures", objects=("cabinet", "chest"), views_per_job=4,
        candidates_per_view=8, keep_per_view=2, backend="native",
        doc="CI: the fixture cabinet (drawer, door) and chest (lid), 3 jobs x 4 views x 8 "
            "candidates on the native backend; ~1 min on 2 CPU cores."),
    # debug with 3x the views and up to 4 kept per view: enough samples (>= 64) for the
    # ``debug`` train config's n_samples, so the README's gen-data -> train chain runs.
    "debug64": DataConfig(
        name="debug64", source="fixtures", objects=("cabinet", "chest"), views_per_job=12,
        candidates_per_view=8, keep_per_view=4, backend="native",
        doc="crayon-jax gen-data --config debug64 --out runs/data_debug64: the fixtures, 3 "
            "jobs x 12 views x 8 candidates, up to 4 kept per view: 74 samples in ~20 s on 2 "
            "CPU cores, enough for crayon-jax train --config debug."),
    "paper": DataConfig(
        name="paper", views_per_job=64, candidates_per_view=32, keep_per_view=3, rounds=2,
        target_samples=10_000, backend="native", workers=0,
        doc="~10k samples from the seen-category train objects (the paper's size): 11,509 in "
            "2.4 min on the H100 machine (EGL renders, native validation in one process per "
            "core). MJX validation (--backend mjx) compiles once per job: 967 samples in "
            "8 min with 12 threads on an H200 (BENCHMARKS.md)."),
    # The 2-core CPU dataset of the ``cpu`` train config. Explicit objects (every train-split
    # object, categories interleaved: see interleaved_train_objects) make the job order the
    # per-category quota; plan_jobs labels each job with its split and the training loader
    # keeps only split "train" (tests/data/test_val_split.py). 16 views of 16 candidates per
    # job: one job took 12 s on one core (8.4 s settle + render, 3.6 s native validation).
    "cpu": DataConfig(
        name="cpu", objects=interleaved_train_objects(), views_per_job=16,
        candidates_per_view=16, keep_per_view=3, rounds=2, target_samples=3000,
        backend="native", workers=2,
        doc="nice -n 5 python -m experiments.gen_data --config cpu --assets mjcf_assets "
            "--out runs/data_cpu: 3,058 samples in 148 jobs (33,776 attempts) from the 82 "
            "train-split objects, 17.0 min on the 2-core CPU (2026-12-17); CoffeeMachine 0, "
            "Stapler 3, Toilet 5 samples (yield < 1 %), Faucet 618. Killed early it is still "
            "a valid dataset (whole shards only)."),
}


def get_config(name: str, **overrides) -> DataConfig:
    """A named config, optionally with fields replaced.

    Raises:
      KeyError: unknown name (with a did-you-mean suggestion).
    """
    return pick(CONFIGS, name, "data config", **overrides)
