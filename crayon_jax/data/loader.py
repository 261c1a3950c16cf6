"""Reads generated shards back as fixed-shape numpy batches (prompts drawn on the fly)."""

from __future__ import annotations

import hashlib
import json
import queue
import threading
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from flax import struct

from crayon_jax import constants
from crayon_jax.data import splits
from crayon_jax.data.augment import Augment, augment
from crayon_jax.data.shards import SCHEMA_VERSION
from crayon_jax.prompts import draw
from crayon_jax.types import Prompt, tree_index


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


@struct.dataclass
class ViewLabels:
    """The stored view and ground truth behind each sample of a ``Batch``, beyond what
    training reads (checks and notebooks; ``iterate_batches(..., labels=True)``).

    Attributes:
      rgb: ``[B, 336, 336, 3]`` uint8, the render with no prompt drawn.
      depth: ``[B, 336, 336]`` float32, camera-frame z (m).
      world_from_cam: ``[B, 4, 4]`` float32 camera pose (OpenCV axes).
      pose_world: ``[B, 4, 3]`` float32, world frame rows contact P, z, y, M.
      task_sign: ``[B]`` int8, +1 pull, -1 push.
      split: ``[B]`` str, train | test_seen | test_unseen.
    """

    rgb: np.ndarray
    depth: np.ndarray
    world_from_cam: np.ndarray
    pose_world: np.ndarray
    task_sign: np.ndarray
    split: np.ndarray


@struct.dataclass
class Batch:
    """One fixed-shape host batch of B samples (numpy arrays; what ``train.step`` reads).

    Attributes:
      image: ``[B, 336, 336, 3]`` uint8, the render with the level's crayons drawn (the
        clean render under ``visual_prompt=False``; the perturbed strokes where prompt noise
        applied).
      question: ``[B]`` str, the level's question (augmented: noisy 2D numbers, or the masked
        answer); answer: ``[B]`` str, ground truth.
      level: ``[B]`` str, prompt level of each sample ("a".."d").
      valid: ``[B]`` bool, False for padding (a last partial batch repeats its first sample).
      K: ``[B, 3, 3]`` float32 intrinsics.
      pose_cam: ``[B, 4, 3]`` float32, camera frame rows contact P, z, y, M.
      pixel: ``[B, 2]`` int32 contact pixel (row, col).
      contact_px, up_px, forward_px, move_px: ``[B, 2]`` float32 prompt (``types.Prompt``),
        always the clean one (L_P's target), whatever noise was drawn.
      prompt_valid: ``[B, 4]`` bool.
      object_id, category: ``[B]`` str.
      index: ``[B, 2]`` int64 (shard, row) of each sample in the dataset.
      labels: the stored views (``iterate_batches(..., labels=True)``), else None.
    """

    image: np.ndarray
    question: np.ndarray
    answer: np.ndarray
    level: np.ndarray
    valid: np.ndarray
    K: np.ndarray
    pose_cam: np.ndarray
    pixel: np.ndarray
    contact_px: np.ndarray
    up_px: np.ndarray
    forward_px: np.ndarray
    move_px: np.ndarray
    prompt_valid: np.ndarray
    object_id: np.ndarray
    category: np.ndarray
    index: np.ndarray
    labels: ViewLabels | None = None

    def __getitem__(self, key: str) -> np.ndarray:
        """Field by name, so code written for the loader dicts reads a Batch unchanged."""
        return getattr(self, key)

    def __len__(self) -> int:
        return int(self.valid.shape[0])


_STREAM_FIELDS = ("rgb", "answer", "K", "pose_cam", "pixel", "contact_px", "up_px",
                  "forward_px", "move_px", "prompt_valid", "object_id", "category")
_LABEL_FIELDS = ("rgb", "depth", "world_from_cam", "pose_world", "task_sign", "split")


def _to_batch(c: dict, images: np.ndarray, questions: np.ndarray, levels: np.ndarray,
              chunk: np.ndarray, n_real: int, labels: ViewLabels | None = None) -> Batch:
    """A Batch from stacked shard columns ``c`` (``_STREAM_FIELDS``) of the samples ``chunk
    [B, 2]`` (the first ``n_real`` real, the rest padding) and their drawn images/questions."""
    return Batch(image=images, question=questions,
                 answer=c["answer"], level=levels,
                 valid=np.arange(len(chunk)) < n_real, K=c["K"].astype(np.float32),
                 pose_cam=c["pose_cam"].astype(np.float32), pixel=c["pixel"],
                 contact_px=c["contact_px"], up_px=c["up_px"], forward_px=c["forward_px"],
                 move_px=c["move_px"], prompt_valid=c["prompt_valid"],
                 object_id=c["object_id"], category=c["category"], index=chunk.copy(),
                 labels=labels)


def iterate_batches(root: str | Path, batch_size: int, level: str = "d",
                    split: str | None = None, shuffle: bool = True, seed: int = 0,
                    epochs: int = 1, drop_remainder: bool = False, labels: bool = False
                    ) -> Iterator[Batch]:
    """Yields fixed-shape numpy ``Batch``es (the type ``ShardStream`` yields), in one pass
    per epoch over the samples held in memory shard by shard.

    A last partial batch is padded by repeating its first sample (``valid`` False there).

    Args:
      root: dataset folder; batch_size: B.
      level: "a" | "b" | "c" | "d", or "mixed" (uniform per sample).
      split: only samples of this split (None = all).
      shuffle: sample order shuffled per epoch (seeded); seed: its seed.
      epochs: passes over the data.
      drop_remainder: drop a last partial batch instead of padding it.
      labels: also return each sample's stored view (``Batch.labels``, a ``ViewLabels``).

    Raises:
      ValueError: unknown level, or no sample of ``split``; FileNotFoundError / ValueError:
        as ``Dataset``.
    """
    if level not in (*constants.LEVELS, "mixed"):
        raise ValueError(f"unknown prompt level {level!r}; use a, b, c, d or mixed")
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
            yield _batch(ds, chunk, level, rng, n_real, labels)


def _batch(ds: Dataset, chunk: np.ndarray, level: str, rng, n_real: int, labels: bool
           ) -> Batch:
    samples, images, questions, levels = [], [], [], []
    for s, r in chunk:
        sh = ds.shard(int(s))
        sample = {k: sh[k][r] for k in sh if k not in ("meta", "n") and sh[k].ndim > 0
                  and sh[k].shape[0] == sh["n"]}
        lv = rng.choice(constants.LEVELS) if level == "mixed" else level
        images.append(draw.draw_prompt(sample["rgb"], prompt_of(sample), lv))
        questions.append(str(sample[f"question_{lv}"]))
        levels.append(lv)
        samples.append(sample)
    keys = dict.fromkeys(_STREAM_FIELDS + (_LABEL_FIELDS if labels else ()))
    c = {k: np.stack([smp[k] for smp in samples]) for k in keys}
    view = ViewLabels(**{k: c[k] for k in _LABEL_FIELDS}) if labels else None
    return _to_batch(c, np.stack(images), np.array(questions), np.array(levels), chunk, n_real,
                     view)


# -- validation split and streaming (training over a whole dataset) ---------------------------

VAL_FRACTION = 0.15
VAL_MIN_TRAIN_OBJECTS = 4  # categories with fewer train objects keep them all for training


def _val_order(object_id: str) -> str:
    # Its own hash (not splits.object_order), so the held-out objects are not simply the last train
    # objects of the train/test cut.
    return hashlib.sha1(f"val:{object_id}".encode()).hexdigest()


def val_objects(split_table: dict[str, dict] | None = None,
                fraction: float = VAL_FRACTION) -> tuple[str, ...]:
    """Train-split objects held out for validation (deterministic, by object id).

    Per seen category with at least ``VAL_MIN_TRAIN_OBJECTS`` train objects, the first
    ``max(1, round(fraction * n))`` of them in the order of ``sha1("val:" + id)`` are held
    out; categories with fewer keep every object for training (one Door, one Refrigerator:
    holding those out would leave the category unseen). Only ``train``-split objects are ever
    chosen, so no test_seen / test_unseen object reaches training or validation.

    Args:
      split_table: ``splits.load_splits()`` output (default: the committed split file).
      fraction: share of a category's train objects held out.

    Returns:
      sorted object ids (10 of the 82 train objects of the committed split file).
    """
    table = splits.load_splits() if split_table is None else split_table
    by_cat: dict[str, list[str]] = {}
    for oid, rec in table.items():
        if rec["split"] == "train":
            by_cat.setdefault(rec["category"], []).append(str(oid))
    out = []
    for ids in by_cat.values():
        if len(ids) >= VAL_MIN_TRAIN_OBJECTS:
            out += sorted(ids, key=_val_order)[:max(1, round(fraction * len(ids)))]
    return tuple(sorted(out, key=lambda s: (len(s), s)))


class ShardStream:
    """Batches streamed from a dataset's shards (only a window of shards in memory).

    The sample order of epoch ``e`` is a pure function of ``(seed, e)``: shards are permuted,
    then samples shuffled within windows of ``window`` shards, so each shard is read once per
    epoch and at most ``window`` shards are held decompressed. Global batch ``i`` (epoch
    ``i // batches_per_epoch``), its prompt levels (``mixed``: drawn from ``(seed, i)``)
    and its augmentation (another generator seeded by ``(seed, i)``) depend on nothing
    else, so ``batches(start=i)`` resumes a run exactly without reading the batches before
    it.

    Args:
      root: dataset folder; batch_size: B.
      level: "a".."d" or "mixed".
      split: only samples of this split (``train`` for training data; None = all).
      include: if given, only samples of these object ids; exclude: never these object ids
        (e.g. ``val_objects()`` for the training stream).
      shuffle: shuffle per epoch (False: shard then row order); seed: its seed.
      drop_remainder: every batch full (training); else a last partial batch is padded.
      window: shards shuffled together.
      augment: ``data.augment.Augment`` applied to ``batches`` / ``batch`` (training); never to
        the fixed evaluation sets of ``take`` / ``epoch_batches``. None or off: no change.
      visual_prompt: draw the crayons (False: the clean render, the paper's "w/o visual
        prompt"; the question text is unchanged).

    Raises:
      FileNotFoundError / ValueError: as ``Dataset``; ValueError when no sample is selected.
    """

    def __init__(self, root: str | Path, batch_size: int, *, level: str = "d",
                 split: str | None = "train", include=None, exclude=(), shuffle: bool = True,
                 seed: int = 0, drop_remainder: bool = True, window: int = 8,
                 augment: Augment | None = None, visual_prompt: bool = True):
        if level not in (*constants.LEVELS, "mixed"):
            raise ValueError(f"unknown prompt level {level!r}; use a, b, c, d or mixed")
        self.ds = Dataset(root)
        self.batch_size, self.level, self.shuffle = batch_size, level, shuffle
        self.seed, self.drop_remainder, self.window = seed, drop_remainder, window
        self.augment = augment if augment is not None and augment.on else None
        self.visual_prompt = visual_prompt
        ids = self._object_ids()
        keep = np.ones(len(ids), bool)
        if split is not None:
            keep &= np.array([sp == split for sp in self.ds.splits])
        if include is not None:
            keep &= np.isin(ids, np.array(list(include), str))
        if len(exclude):
            keep &= ~np.isin(ids, np.array(list(exclude), str))
        rows = [(s, r) for s in np.nonzero(keep)[0] for r in range(self.ds.counts[s])]
        self.idx = np.array(rows, np.int64).reshape(-1, 2)
        if len(self.idx) == 0:
            raise ValueError(f"{root}: no sample selected (split {split!r}, include {include}, "
                             f"{len(exclude)} objects excluded)")
        n = len(self.idx)
        self.batches_per_epoch = (n // batch_size if drop_remainder else -(-n // batch_size))
        if self.batches_per_epoch == 0:
            raise ValueError(f"{root}: {n} samples selected, fewer than one batch of "
                             f"{batch_size}")
        self.objects = tuple(sorted(set(ids[keep].tolist())))
        self._cache: dict[int, dict] = {}

    def _object_ids(self) -> np.ndarray:
        out = []
        for p in self.ds.shards:
            with np.load(p) as f:
                out.append(json.loads(str(f["meta"]))["job"]["object_id"])
        return np.array(out, str)

    def __len__(self) -> int:
        """Samples selected (one epoch)."""
        return int(len(self.idx))

    def order(self, epoch: int) -> np.ndarray:
        """``[n, 2]`` (shard, row) of epoch ``epoch``'s samples, in order."""
        order = self.idx
        if not self.shuffle:
            return order
        rng = np.random.default_rng([self.seed, epoch])
        sh = rng.permutation(np.unique(order[:, 0]))
        parts = []
        for start in range(0, len(sh), self.window):
            part = order[np.isin(order[:, 0], sh[start:start + self.window])]
            parts.append(part[rng.permutation(len(part))])
        return np.concatenate(parts)

    def _rows(self, s: int) -> dict:
        if s not in self._cache:
            if len(self._cache) >= self.window:
                self._cache.pop(next(iter(self._cache)))
            try:
                with np.load(self.ds.shards[s]) as f:
                    self._cache[s] = {k: f[k] for k in (*_STREAM_FIELDS, "task_sign",
                                                        "question_a", "question_b",
                                                        "question_c", "question_d")}
            except Exception as e:  # a truncated or corrupt shard: name it
                raise ValueError(f"{self.ds.shards[s]}: unreadable shard ({e}); delete it and "
                                 "rerun experiments/gen_data.py to regenerate it") from e
        return self._cache[s]

    def batch(self, i: int) -> Batch:
        """Global batch ``i`` (epoch ``i // batches_per_epoch``)."""
        epoch, j = divmod(int(i), self.batches_per_epoch)
        chunk = self.order(epoch)[j * self.batch_size:(j + 1) * self.batch_size]
        return self._make(chunk, np.random.default_rng([self.seed, 1_000_003, int(i)]),
                          self._aug_rng(int(i)))

    def batches(self, start: int = 0, stop: int | None = None):
        """Yields ``Batch`` ``start, start + 1, ...`` (endless when ``stop`` is None)."""
        i = start
        order_epoch, order = -1, None
        while stop is None or i < stop:
            epoch, j = divmod(i, self.batches_per_epoch)
            if epoch != order_epoch:
                order_epoch, order = epoch, self.order(epoch)
            chunk = order[j * self.batch_size:(j + 1) * self.batch_size]
            yield self._make(chunk, np.random.default_rng([self.seed, 1_000_003, i]),
                             self._aug_rng(i))
            i += 1

    def take(self, n: int) -> list[Batch]:
        """The first ``n`` samples of the epoch-0 order as batches (the last one padded):
        a fixed evaluation set drawn across the shards."""
        order = self.order(0)[:n]
        B = self.batch_size
        return [self._make(order[i:i + B], np.random.default_rng([self.seed, 7, i]))
                for i in range(0, len(order), B)]

    def epoch_batches(self):
        """Yields one pass over the selected samples (last batch padded, ``valid`` False)."""
        n = -(-len(self.idx) // self.batch_size)
        order = self.order(0)
        for j in range(n):
            chunk = order[j * self.batch_size:(j + 1) * self.batch_size]
            yield self._make(chunk, np.random.default_rng([self.seed, 1_000_003, j]))

    def _aug_rng(self, i: int) -> np.random.Generator | None:
        # Its own stream: the level draws (and so every batch without augmentation) are the
        # same as before augmentation existed.
        return None if self.augment is None else np.random.default_rng(
            [self.seed, 2_000_003, i])

    def _make(self, chunk: np.ndarray, rng, aug_rng=None) -> Batch:
        n_real = len(chunk)
        if n_real < self.batch_size:
            chunk = np.concatenate([chunk, np.repeat(chunk[:1], self.batch_size - n_real, 0)])
        samples, levels = [], []
        for s, r in chunk:
            sh = self._rows(int(s))
            samples.append({k: sh[k][r] for k in sh})
            levels.append(str(rng.choice(constants.LEVELS)) if self.level == "mixed"
                          else self.level)
        c = {k: np.stack([smp[k] for smp in samples]) for k in (*_STREAM_FIELDS, "task_sign")}
        questions = np.array([str(smp[f"question_{lv}"])
                              for smp, lv in zip(samples, levels, strict=True)])
        drawn = prompt_of({k: c[k] for k in ("contact_px", "up_px", "forward_px", "move_px",
                                               "prompt_valid")})
        if aug_rng is not None:
            tasks = np.where(c["task_sign"] > 0, "pull", "push")
            drawn, questions = augment(aug_rng, self.augment, drawn, questions, c["answer"],
                                       np.array(levels), tasks)
        if self.visual_prompt:
            images = np.stack([
                draw.draw_prompt(smp["rgb"], tree_index(drawn, i), lv)
                for i, (smp, lv) in enumerate(zip(samples, levels, strict=True))])
        else:
            images = c["rgb"]
        return _to_batch(c, images, questions, np.array(levels), chunk, n_real)


def prefetch(iterator, size: int = 2):
    """Runs ``iterator`` in a background thread, ``size`` items ahead (host work such as shard
    decompression and crayon drawing overlaps the training step, which releases the GIL).

    An exception in the thread is re-raised in the consumer; closing the returned generator
    (or dropping it) stops the thread after its current item.
    """
    q: queue.Queue = queue.Queue(maxsize=size)
    stop = threading.Event()
    done = object()

    def work():
        try:
            for item in iterator:
                while not stop.is_set():
                    try:
                        q.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put(done)
        except BaseException as e:  # handed to the consumer
            q.put(e)

    t = threading.Thread(target=work, daemon=True, name="crayon-prefetch")
    t.start()
    try:
        while True:
            item = q.get()
            if item is done:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
