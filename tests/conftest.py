"""Test set-up: force JAX onto the CPU (CI has no accelerator)."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
