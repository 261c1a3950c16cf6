"""The shard schema (the data -> train seam): its field check, on hand-made arrays."""

import numpy as np
import pytest

from crayon_jax.data import shards


def _ok(n=3):
    return dict(K=np.zeros((n, 3, 3), np.float32), pixel=np.zeros((n, 2), np.int32),
                answer=np.array(["a"] * n), prompt_valid=np.ones((n, 4), bool))


def test_check_fields_accepts_schema_arrays():
    shards.check_fields(_ok(), 3)
    assert shards.SCHEMA["rgb"][:2] == ("[N, 336, 336, 3]", "uint8")


@pytest.mark.parametrize("bad, match", [
    (dict(K=np.zeros((3, 3, 3), np.float64)), "field 'K'"),  # float64 where float32 is stored
    (dict(pixel=np.zeros((2, 2), np.int32)), "N = 3"),  # 2 samples where 3 are
    (dict(answer=np.zeros(3)), "field 'answer'"),  # numbers where text is
])
def test_check_fields_rejects_wrong_dtype_or_count(bad, match):
    with pytest.raises(ValueError, match=match):
        shards.check_fields({**_ok(), **bad}, 3)


def test_check_fields_rejects_unknown_names():
    with pytest.raises(KeyError, match="imgae"):
        shards.check_fields({"imgae": np.zeros((3, 2))})
