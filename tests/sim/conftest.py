"""Session fixtures for the simulation tests (definitions in sim_helpers.py)."""

from sim_helpers import grasp_scenes, gt_results  # noqa: F401  (pytest fixtures)
