"""crayon_jax: CrayonRobo in JAX/MJX: crayon prompts, a VLA that reads them, and batched
simulated manipulation trials that score it (README, ``../shared/PROTOCOL.md``).

The public names below are what notebooks and users import; each loads on first use.
"""

from crayon_jax.names import lazy_exports

_EXPORTS = {
    "assets": "", "sim": "", "prompts": "", "model": "", "data": "", "train": "", "eval": "",
    "geometry": "", "constants": "", "losses": "", "types": "", "Camera": "types", "Pose": "types",
    "Trial": "types", "Prompt": "types", "Observation": "types", "PosePrediction": "types",
    "Outcome": "types",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
