"""Object splits (PROTOCOL.md §5): unseen categories, seen objects ~70/30 train/test by id."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

UNSEEN_CATEGORIES = ("Laptop", "KitchenPot", "TrashCan", "Box", "Pliers", "Remote")
SPLITS = ("train", "test_seen", "test_unseen")
TRAIN_FRACTION = 0.7
SHARED_SPLIT_FILE = Path(__file__).with_name("splits_shared.json")


def object_order(object_id: str) -> str:
    """Sort key of an object id within its category (the split's and the configs' order)."""
    # A hash of the id orders objects within a category: deterministic, independent of the
    # ids' numeric ranges (which follow PartNet's annotation batches).
    return hashlib.sha1(str(object_id).encode()).hexdigest()


def make_splits(objects: list[dict]) -> dict[str, dict]:
    """Assigns every object a split.

    Args:
      objects: records with ``id`` and ``category`` (e.g. ``index.json``'s ``objects``).

    Returns:
      ``{object_id: {"category": c, "split": s}}``: ``test_unseen`` for the unseen
      categories; per seen category the first ``round(0.7 n)`` objects in hash order are
      ``train`` (at least one, and at least one ``test_seen`` when n >= 2).
    """
    by_cat: dict[str, list[str]] = {}
    for o in objects:
        by_cat.setdefault(o["category"], []).append(str(o["id"]))
    out = {}
    for cat, ids in sorted(by_cat.items()):
        ids = sorted(ids, key=object_order)
        if cat in UNSEEN_CATEGORIES:
            n_train = 0
        else:
            n_train = min(max(1, round(TRAIN_FRACTION * len(ids))), max(1, len(ids) - 1))
        for i, oid in enumerate(ids):
            split = "test_unseen" if cat in UNSEEN_CATEGORIES else (
                "train" if i < n_train else "test_seen")
            out[oid] = {"category": cat, "split": split}
    return dict(sorted(out.items(), key=lambda kv: int(kv[0]) if kv[0].isdigit() else kv[0]))


def write_split_file(index_json: str | Path, out: str | Path = SHARED_SPLIT_FILE) -> dict:
    """Builds the split file from a dataset's ``index.json`` (``python -m crayon_jax.data.splits
    ../shared/partnet_mobility/index.json`` regenerates the committed one)."""
    idx = json.loads(Path(index_json).read_text())
    splits = make_splits(idx["objects"])
    Path(out).write_text(json.dumps(splits, indent=1) + "\n")
    return splits


def load_splits(path: str | Path = SHARED_SPLIT_FILE) -> dict[str, dict]:
    """Reads a split file (default: the committed one over the shared objects)."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"split file {p} not found; build one with write_split_file")
    return json.loads(p.read_text())


def split_of(object_id: str, category: str, splits: dict[str, dict] | None = None) -> str:
    """Split of an object: from the split file, else by category rule (unseen) or hash."""
    splits = load_splits() if splits is None else splits
    if str(object_id) in splits:
        return splits[str(object_id)]["split"]
    if category in UNSEEN_CATEGORIES:
        return "test_unseen"
    # Objects outside the file (a user's full dataset): the same hash rule, per object.
    return "train" if int(object_order(object_id)[:8], 16) / 16**8 < TRAIN_FRACTION else "test_seen"


if __name__ == "__main__":
    import sys

    s = write_split_file(sys.argv[1])
    print({k: sum(v["split"] == k for v in s.values()) for k in SPLITS})
