"""Shared pytest setup: import this checkout's `crayon_jax` (not another editable install)."""

import sys
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parents[1])
if sys.path[0] != _ROOT:
    sys.path.insert(0, _ROOT)
