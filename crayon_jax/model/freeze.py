"""Declarative freeze filters: a regex over "/"-joined param paths selects trainable params."""

from __future__ import annotations

import re

from flax import nnx


def path_str(path) -> str:
    """``("lm", "blocks", 0, "attn", "q", "lora_a") -> "lm/blocks/0/attn/q/lora_a"``."""
    return "/".join(str(getattr(k, "key", k)) for k in path)


def path_filter(pattern: str):
    """NNX filter: ``nnx.Param`` leaves whose path fully matches ``pattern``."""
    rx = re.compile(pattern)
    return nnx.All(nnx.Param, lambda path, _: rx.fullmatch(path_str(path)) is not None)


def split_trainable(model, pattern: str):
    """Splits a model into ``(graphdef, trainable, frozen)`` states by a path regex.

    ``frozen`` holds every other leaf (non-selected params and non-param state); merge with
    ``nnx.merge(graphdef, trainable, frozen)``.
    """
    return nnx.split(model, path_filter(pattern), ...)


def trainable_paths(model, pattern: str) -> list[str]:
    """Paths of the params ``pattern`` selects (for logs and tests)."""
    return [path_str(p) for p, _ in nnx.to_flat_state(nnx.state(model, path_filter(pattern)))]
