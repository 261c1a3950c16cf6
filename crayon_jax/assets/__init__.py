"""PartNet-Mobility -> MJCF converter (offline, host-only; its only output is files)."""

from crayon_jax.names import lazy_exports

_EXPORTS = {
    "convert": "", "urdf": "", "meshes": "", "mjcf": "", "manifest": "", "stability": "",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
