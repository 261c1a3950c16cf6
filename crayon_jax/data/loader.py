"""Reads generated shards back as fixed-shape numpy batches (prompts drawn on the fly)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from crayon_jax.data.generate import SCHEMA, SCHEMA_VERSION
from crayon_jax.prompts import draw, templates
from crayon_jax.types import Prompt

DEFAULT_FIELDS = ("rgb", "depth", "K", "world_from_cam", "pose_world", "pose_cam", "pixel",
                  "contact_px", "up_px", "forward_px", "move_px", "prompt_valid", "answer",
                  "task_sign", "object_id", "category", "split")


class Dataset:
    """A generated dataset folder: its shards, sample counts and per-sample access.

    Args:
      root: folder written by ``generate.generate``.

    Raises:
      FileNotFoundError: no ``schema.json`` or no shards; ValueError: another schema version.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root)
        schema = self.root / "schema.json"
        if not schema.is_file():
            raise FileNotFoundError(f"{self.root} is not a dataset (no schema.json); generate "
                                    "one with experiments/gen_data.py")
        version = json.loads(schema.read_text()).get("version")
        if version != SCHEMA_VERSION:
            raise ValueError(f"{self.root}: schema version {version}, this code reads "
                             f"{SCHEMA_VERSION}; regenerate the dataset")
        self.shards = sorted(self.root.glob("shard_*.npz"))
        if not self.shards:
            raise FileNotFoundError(f"{self.root} has no shards yet")
        self.counts = []
        self.splits = []
        for p in self.shards:
            with np.load(p) as f:
                self.counts.append(int(f["n"]))
                self.splits.append(json.loads(str(f["meta"]))["job"]["split"])
        self._cache: tuple[int, dict] | None = None

    def __len__(self) -> int:
        return int(sum(self.counts))

    def shard(self, i: int) -> dict:
        """All arrays of shard ``i`` (the last one read is cached)."""
        if self._cache is None or self._cache[0] != i:
            with np.load(self.shards[i]) as f:
                self._cache = (i, {k: f[k] for k in f.files})
        return self._cache[1]

    def index(self, split: str | None = None) -> np.ndarray:
        """``[N, 2]`` (shard, row) of every sample, optionally of one split."""
        rows = [(s, r) for s, (n, sp) in enumerate(zip(self.counts, self.splits, strict=True))
                if split is None or sp == split for r in range(n)]
        return np.array(rows, np.int64).reshape(-1, 2)


def prompt_of(sample: dict) -> Prompt:
    """The Prompt stored with one sample."""
    return Prompt(contact_px=sample["contact_px"], up_px=sample["up_px"],
                  forward_px=sample["forward_px"], move_px=sample["move_px"],
                  valid=sample["prompt_valid"])


def iterate_batches(root: str | Path, batch_size: int, level: str = "d",
                    split: str | None = None, fields: tuple[str, ...] = DEFAULT_FIELDS,
                    shuffle: bool = True, seed: int = 0, epochs: int = 1,
                    drop_remainder: bool = False) -> Iterator[dict]:
    """Yields fixed-shape numpy batches.

    Each batch has ``image [B, 336, 336, 3]`` uint8 (the render with the level's crayons
    drawn), ``question [B]`` str (the level's question), ``level [B]`` str, the requested
    ``fields`` (shapes in ``generate.SCHEMA`` with N -> B) and ``valid [B]`` bool (False for
    padding in a last partial batch, which repeats sample 0).

    Args:
      root: dataset folder; batch_size: B.
      level: "a" | "b" | "c" | "d", or "mixed" (uniform per sample).
      split: only samples of this split (None = all).
      shuffle: sample order shuffled per epoch (seeded); seed: its seed.
      epochs: passes over the data.
      drop_remainder: drop a last partial batch instead of padding it.
    """
    if level not in (*templates.LEVELS, "mixed"):
        raise ValueError(f"unknown prompt level {level!r}; use a, b, c, d or mixed")
    unknown = [f for f in fields if f not in SCHEMA]
    if unknown:
        raise KeyError(f"unknown dataset fields {unknown}; known: {sorted(SCHEMA)}")
    ds = Dataset(root)
    idx = ds.index(split)
    if len(idx) == 0:
        raise ValueError(f"{root}: no samples of split {split!r}")
    rng = np.random.default_rng(seed)
    for _ in range(epochs):
        order = idx[np.lexsort((idx[:, 1], idx[:, 0]))]
        if shuffle:
            # Shuffle shards, then samples within windows of 8 shards: random enough, while
            # each shard is decompressed once per epoch.
            sh = rng.permutation(np.unique(order[:, 0]))
            order = np.concatenate([order[order[:, 0] == s] for s in sh])
            win = []
            for start in range(0, len(sh), 8):
                part = order[np.isin(order[:, 0], sh[start:start + 8])]
                win.append(part[rng.permutation(len(part))])
            order = np.concatenate(win)
        for start in range(0, len(order), batch_size):
            chunk = order[start:start + batch_size]
            n_real = len(chunk)
            if n_real < batch_size:
                if drop_remainder:
                    break
                chunk = np.concatenate([chunk, np.repeat(chunk[:1], batch_size - n_real, 0)])
            yield _batch(ds, chunk, level, fields, rng, n_real)


def _batch(ds: Dataset, chunk: np.ndarray, level: str, fields, rng, n_real: int) -> dict:
    cols = {f: [] for f in fields}
    images, questions, levels = [], [], []
    for s, r in chunk:
        sh = ds.shard(int(s))
        sample = {k: sh[k][r] for k in sh if k not in ("meta", "n") and sh[k].ndim > 0
                  and sh[k].shape[0] == sh["n"]}
        lv = rng.choice(templates.LEVELS) if level == "mixed" else level
        images.append(draw.draw_prompt(sample["rgb"], prompt_of(sample), lv))
        questions.append(str(sample[f"question_{lv}"]))
        levels.append(lv)
        for f in fields:
            cols[f].append(sample[f])
    out = {f: np.stack(v) for f, v in cols.items()}
    out.update(image=np.stack(images), question=np.array(questions), level=np.array(levels),
               valid=np.arange(len(chunk)) < n_real)
    return out
