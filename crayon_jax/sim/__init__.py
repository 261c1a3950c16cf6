"""Simulation: scenes (fixtures, converted PartNet objects), the trial plan, batched MJX and
native MuJoCo rollouts, scoring (PROTOCOL.md §1-3)."""

from crayon_jax.names import lazy_exports

_EXPORTS = {
    "config": "", "fixtures": "", "partnet": "", "samplers": "", "plan": "", "rollout": "",
    "native": "", "success": "", "tasks": "", "render": "", "scene": "", "get_preset": "config",
    "SimConfig": "config", "make_fixture": "fixtures", "make_rollout_fn": "rollout",
    "make_native_rollout_fn": "native", "make_task_rollout_fn": "tasks", "SceneRenderer": "render",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
