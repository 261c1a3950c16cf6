"""The VLA (Flax NNX): configs, layers, tokenizer, decoding and the policy function."""

from crayon_jax.names import lazy_exports

_EXPORTS = {
    "config": "", "layers": "", "vla": "", "heads": "", "tokenizer": "", "decode": "",
    "policy": "", "freeze": "", "make_policy_fn": "policy", "CompiledPolicy": "policy",
}
__all__ = sorted(_EXPORTS)
__getattr__, __dir__ = lazy_exports(__name__, _EXPORTS)
