"""Training: teacher-forced steps over loader batches (``step.py``), the loop, checkpoints."""

from crayon_jax.names import lazy_exports

_EXPORTS = {
    "config": "", "step": "", "loop": "", "checkpoint": "", "answers": "",
    "make_train_step": "step", "batch_from_loader": "step",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
