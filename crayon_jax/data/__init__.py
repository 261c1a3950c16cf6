"""Training data: splits, generation (sim + prompts -> shards of ``shards.SCHEMA``) and
loading (``loader``, numpy only on the train side)."""

from crayon_jax.names import lazy_exports

_EXPORTS = {
    "config": "", "generate": "", "loader": "", "shards": "", "splits": "", "candidates": "",
    "augment": "", "actionability": "", "ShardStream": "loader", "Batch": "loader",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
