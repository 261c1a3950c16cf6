"""Committed split file: PROTOCOL.md §5 rules over the shared objects."""

import json

import pytest
from partnet_ci import PARTNET

from crayon_jax.data import splits


def test_rules_on_a_made_up_index():
    objs = [{"id": str(i), "category": "Safe"} for i in range(10)]
    objs += [{"id": "100", "category": "Laptop"}, {"id": "200", "category": "Door"}]
    s = splits.make_splits(objs)
    safe = [v["split"] for k, v in s.items() if v["category"] == "Safe"]
    assert safe.count("train") == 7 and safe.count("test_seen") == 3
    assert s["100"]["split"] == "test_unseen" and s["200"]["split"] == "train"
    assert splits.make_splits(list(reversed(objs))) == s  # order-independent


def test_committed_file_matches_the_shared_index():
    index = PARTNET / "index.json"
    if not index.is_file():
        pytest.skip(f"{index} not found")
    objs = json.loads(index.read_text())["objects"]
    assert splits.load_splits() == splits.make_splits(objs)
    table = splits.load_splits()
    for v in table.values():
        assert (v["split"] == "test_unseen") == (v["category"] in splits.UNSEEN_CATEGORIES)
    assert splits.split_of("999999", "Laptop", table) == "test_unseen"
