"""The atomic writer: content, permissions, the old file kept and no temp left on failure."""

import json
import os

import numpy as np
import pytest

from crayon_jax import fileio


def test_writes_with_default_mode_and_replaces(tmp_path):
    p = tmp_path / "sub" / "a.json"
    fileio.write_json(p, {"x": 1})
    assert json.loads(p.read_text()) == {"x": 1}
    mask = os.umask(0)
    os.umask(mask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~mask  # not mkstemp's 0600
    fileio.write_npz(tmp_path / "b.npz", {"v": np.arange(3)}, compressed=True, fsync=True)
    with np.load(tmp_path / "b.npz") as f:
        np.testing.assert_array_equal(f["v"], [0, 1, 2])


def test_failed_write_keeps_the_old_file_and_leaves_no_temp(tmp_path):
    p = tmp_path / "c.bin"
    fileio.write_bytes(p, b"old")
    with pytest.raises(KeyboardInterrupt):
        with fileio.atomic_open(p) as f:
            f.write(b"half")
            raise KeyboardInterrupt
    assert p.read_bytes() == b"old"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["c.bin"]
