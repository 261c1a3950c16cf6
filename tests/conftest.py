"""Test set-up: force JAX onto the CPU (CI has no accelerator) and import this checkout's
``crayon_jax`` (not another editable install, e.g. from a second worktree)."""

import os
import sys
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

_ROOT = str(Path(__file__).resolve().parents[1])
if sys.path[0] != _ROOT:
    sys.path.insert(0, _ROOT)
