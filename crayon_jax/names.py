"""The one "did you mean" lookup for names a user types (configs, presets, policies, fields)."""

from __future__ import annotations

import difflib
from collections.abc import Iterable


def did_you_mean(name: str, known: Iterable[str]) -> str:
    """``"; did you mean 'x'?"`` for the closest known name, or ``""`` if none is close.

    Args:
      name: what the user wrote; known: the valid names.
    """
    close = difflib.get_close_matches(name, list(known), n=1)
    return f"; did you mean {close[0]!r}?" if close else ""


def pick(table: dict, name: str, what: str, **overrides):
    """``table[name]`` (a named config or preset), with dataclass fields replaced by
    ``overrides``.

    Raises:
      KeyError: ``name`` is not in ``table`` (naming ``what``, with a did-you-mean and the
        known names).
    """
    if name not in table:
        raise KeyError(f"unknown {what} {name!r}{did_you_mean(name, table)} "
                       f"known: {sorted(table)}")
    if not overrides:
        return table[name]
    import dataclasses

    return dataclasses.replace(table[name], **overrides)


def lazy_exports(package: str, exports: dict[str, str]):
    """A package's public names, imported on first use (PEP 562), so ``import crayon_jax``
    stays cheap (no JAX, MuJoCo or Flax until a name is used).

    Args:
      package: the package's ``__name__``.
      exports: public name -> the module (relative to ``package``) that defines it; a name
        mapped to ``""`` is a submodule of that name.

    Returns:
      (``__getattr__``, ``__dir__``) for the package's ``__init__``.
    """
    import importlib

    def __getattr__(name: str):
        if name not in exports:
            raise AttributeError(f"module {package!r} has no attribute {name!r}"
                                 f"{did_you_mean(name, exports)}")
        where = exports[name]
        if not where:
            return importlib.import_module(f"{package}.{name}")
        return getattr(importlib.import_module(f"{package}.{where}"), name)

    def __dir__():
        return sorted(exports)

    return __getattr__, __dir__
