"""Training checkpoints: a TrainState's arrays in one ``.npz``, written atomically, plus meta.

A checkpoint is ``<dir>/ckpt.npz``: every array leaf of the state (trainable params, frozen
params, optimizer state, step) under its pytree path, and a ``__meta__`` entry holding JSON
(what the loop needs to go on: history, streak, config fingerprint). Restoring needs a template
state of the same structure (``make_train_step`` on a freshly created model): the file is
checked leaf by leaf against it (path, shape, dtype), so a checkpoint from another config or
model fails with the first mismatching path instead of loading garbage.
"""

from __future__ import annotations

import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from crayon_jax import fileio

CKPT_NAME = "ckpt.npz"
_META = "__meta__"


class CheckpointError(ValueError):
    """A checkpoint that cannot be restored into the given state (names the file and leaf)."""


def _is_key(x) -> bool:
    return jnp.issubdtype(getattr(x, "dtype", np.float32), jax.dtypes.prng_key)


def _leaves(state) -> list[tuple[str, jax.Array]]:
    """``(path string, leaf)`` for every array leaf, in tree order (typed PRNG keys as their
    raw key data)."""
    flat, _ = jax.tree_util.tree_flatten_with_path(state)
    return [(jax.tree_util.keystr(p), jax.random.key_data(x) if _is_key(x) else x)
            for p, x in flat]


def save(ckpt_dir: str | Path, state, meta: dict) -> Path:
    """Writes ``state`` and ``meta`` to ``<ckpt_dir>/ckpt.npz`` (temp file, then ``os.replace``).

    Args:
      ckpt_dir: folder (created).
      state: a pytree of arrays (``TrainState``: its ``graphdef`` is static and not stored).
      meta: JSON-serialisable dict stored next to the arrays.

    Returns:
      the checkpoint path. A run killed while writing leaves the previous checkpoint intact.
    """
    path = Path(ckpt_dir) / CKPT_NAME
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"{i:05d}{k}": np.asarray(x) for i, (k, x) in enumerate(_leaves(state))}
    arrays[_META] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    fileio.write_npz(path, arrays, fsync=True)
    return path


def _existing(ckpt_dir: str | Path) -> Path:
    """``<ckpt_dir>/ckpt.npz``; FileNotFoundError when it is not there."""
    path = Path(ckpt_dir) / CKPT_NAME
    if not path.is_file():
        raise FileNotFoundError(f"no checkpoint at {path}")
    return path


def exists(ckpt_dir: str | Path) -> bool:
    """True when ``<ckpt_dir>/ckpt.npz`` is there."""
    return (Path(ckpt_dir) / CKPT_NAME).is_file()


def read_meta(ckpt_dir: str | Path) -> dict:
    """The meta dict of ``<ckpt_dir>/ckpt.npz`` (no arrays are read).

    Raises:
      FileNotFoundError: no checkpoint; CheckpointError: unreadable file or meta.
    """
    path = _existing(ckpt_dir)
    try:
        with np.load(path) as z:
            return json.loads(z[_META].tobytes().decode())
    except Exception as e:  # zipfile/OS errors, a missing entry, bad JSON
        raise CheckpointError(f"{path}: unreadable checkpoint meta ({e})") from e


def restore(ckpt_dir: str | Path, template):
    """Reads ``<ckpt_dir>/ckpt.npz`` into the structure of ``template``.

    Args:
      ckpt_dir: folder holding ``ckpt.npz``.
      template: a state of the same pytree structure (its values are ignored: it may be
        abstract, ``jax.eval_shape`` of the state's constructor, where no leaf is a typed
        PRNG key).

    Returns:
      ``(state, meta)``: leaves replaced by the stored arrays (as jnp arrays), and the meta
      dict.

    Raises:
      FileNotFoundError: no checkpoint in ``ckpt_dir``.
      CheckpointError: unreadable file, or a leaf whose path, shape or dtype differs from the
        template's (another model or config; delete the folder or pick another ``--out``).
    """
    path = _existing(ckpt_dir)
    try:
        with np.load(path) as z:
            stored = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile/pickle/OS errors of a damaged file
        raise CheckpointError(f"{path}: unreadable checkpoint ({e}); delete it to start "
                              "over") from e
    try:
        meta = json.loads(stored.pop(_META).tobytes().decode())
    except (KeyError, ValueError) as e:
        raise CheckpointError(f"{path}: no readable {_META} entry; not a crayon_jax "
                              "checkpoint") from e
    want = _leaves(template)
    keys = sorted(stored)
    if len(keys) != len(want):
        raise CheckpointError(f"{path}: {len(keys)} arrays stored, the state has {len(want)}; "
                              "it was written for another model or config")
    new = []
    for key, (name, ref) in zip(keys, want, strict=True):
        x = stored[key]
        if key[5:] != name or x.shape != tuple(ref.shape) or x.dtype != np.dtype(ref.dtype):
            raise CheckpointError(
                f"{path}: leaf {key[5:]} {x.shape} {x.dtype} does not match the state's "
                f"{name} {tuple(ref.shape)} {np.dtype(ref.dtype)}; it was written for another "
                "model or config")
        new.append(jnp.asarray(x))
    leaves, treedef = jax.tree_util.tree_flatten(template)
    new = [jax.random.wrap_key_data(x, impl=jax.random.key_impl(t)) if _is_key(t) else x
           for x, t in zip(new, leaves, strict=True)]
    return jax.tree_util.tree_unflatten(treedef, new), meta
