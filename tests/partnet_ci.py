"""Where the shared PartNet-Mobility data lives, and the CI subset of it."""

from pathlib import Path

PARTNET = Path(__file__).resolve().parents[2] / "shared" / "partnet_mobility"
# CI subset: 10 objects from 8 categories, converted once per session (tests/conftest.py).
CI_IDS = ["10040", "3763", "101564", "21473", "40147", "148", "7221", "100189", "103485", "11700"]
