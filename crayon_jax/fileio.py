"""The one atomic file writer: a temp file beside the target, then ``os.replace``.

A killed run never leaves a half-written file (the old file, if any, stays whole), an
interrupted write (Ctrl-C included) removes its temp file, and the result gets the user's
default permissions (``0o666 & ~umask``, not ``mkstemp``'s 0600).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np

CACHE_OFF = ("", "off", "0")  # the settings of a cache folder variable that switch it off


def cache_dir_setting(value: str | None) -> str | None:
    """The folder a cache setting (an environment variable's value) names, or None where the
    setting is one of ``CACHE_OFF`` (any case, surrounding spaces ignored) or unset."""
    if value is None or value.strip().lower() in CACHE_OFF:
        return None
    return value


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_open(path: str | Path, fsync: bool = False) -> Iterator[io.BufferedWriter]:
    """A binary file to write ``path``'s new content into; renamed onto ``path`` on success.

    Args:
      path: target file (its folder is created).
      fsync: flush the data to disk before the rename (shards, checkpoints).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            yield f
            if fsync:
                f.flush()
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def make_temp_dir(parent: str | Path, prefix: str) -> Path:
    """A new temp folder in ``parent`` with the user's default mode (``0o777 & ~umask``;
    ``tempfile.mkdtemp`` makes it 0700, which a folder renamed into place would keep)."""
    tmp = Path(tempfile.mkdtemp(prefix=prefix, dir=parent))
    os.chmod(tmp, 0o777 & ~_umask())
    return tmp


def write_bytes(path: str | Path, data: bytes, fsync: bool = False) -> None:
    """Writes ``data`` to ``path`` atomically."""
    with atomic_open(path, fsync) as f:
        f.write(data)


def write_json(path: str | Path, obj, indent: int | None = 1) -> None:
    """Writes ``obj`` as JSON (a trailing newline) to ``path`` atomically."""
    write_bytes(path, (json.dumps(obj, indent=indent) + "\n").encode())


def write_npz(path: str | Path, arrays: dict, compressed: bool = False,
              fsync: bool = False) -> None:
    """Writes ``arrays`` as an ``.npz`` to ``path`` atomically (``np.savez[_compressed]``)."""
    with atomic_open(path, fsync) as f:
        (np.savez_compressed if compressed else np.savez)(f, **arrays)
