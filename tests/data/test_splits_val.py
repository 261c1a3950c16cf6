"""Validation objects and the cpu data config's object list: train-split objects only."""

from crayon_jax.data import loader, splits
from crayon_jax.data.config import get_config, interleaved_train_objects


def test_val_objects_are_train_objects_never_test():
    table = splits.load_splits()
    val = loader.val_objects()
    assert val == loader.val_objects()  # deterministic
    assert len(set(val)) == len(val) == 10
    assert all(table[v]["split"] == "train" for v in val)
    tests = {k for k, r in table.items() if r["split"] != "train"}
    assert not tests & set(val)
    # Every category keeps train objects; only categories of >= 4 train objects give any.
    for cat in {table[v]["category"] for v in val}:
        n_train = sum(r["category"] == cat and r["split"] == "train" for r in table.values())
        n_val = sum(table[v]["category"] == cat for v in val)
        assert n_train >= loader.VAL_MIN_TRAIN_OBJECTS and 1 <= n_val < n_train


def test_val_objects_of_a_table_without_train_objects_is_empty():
    table = {"1": {"category": "Laptop", "split": "test_unseen"},
             "2": {"category": "Door", "split": "test_seen"}}
    assert loader.val_objects(table) == ()


def test_cpu_data_config_lists_every_train_object_once_categories_interleaved():
    table = splits.load_splits()
    objs = get_config("cpu").objects
    train = [k for k, r in table.items() if r["split"] == "train"]
    assert sorted(objs) == sorted(train) and len(objs) == len(set(objs)) == 82
    cats = sorted({table[k]["category"] for k in train})
    first = [table[o]["category"] for o in objs[:len(cats)]]
    assert first == cats  # one object of every category before any category's second
    assert interleaved_train_objects({"9": {"category": "Box", "split": "test_unseen"}}) == ()
