"""Crayon visual prompts: drawing, texts, extraction, lifting (PROTOCOL.md §6)."""

from crayon_jax.names import lazy_exports

_EXPORTS = {
    "draw": "", "extract": "", "lift": "", "templates": "", "text": "", "auto": "", "noise": "",
    "prompt_from_pose": "draw", "draw_prompt": "draw", "extract_prompt": "extract",
    "pose_from_prediction": "lift", "pose_from_prompt": "lift",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
