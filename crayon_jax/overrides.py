"""Typed ``field=value`` overrides of a config dataclass: the one parser behind every ``--set``."""

from __future__ import annotations

import dataclasses
import json
import types
import typing

from crayon_jax.names import did_you_mean

_TRUE, _FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def parse_value(tp, text: str):
    """``text`` read as a value of type ``tp`` (a resolved type hint).

    Bools read true/false/1/0/yes/no/on/off; ``X | None`` reads ``none`` as None; tuples read a
    JSON list or a comma list (``a,b``; ``""`` is the empty tuple), element by element;
    anything else (dicts, ``object``) reads JSON, falling back to the text itself.

    Raises:
      ValueError: ``text`` is not a value of ``tp`` (the message names the expected form).
    """
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if text.strip().lower() in ("none", "null") and type(None) in args:
            return None
        rest = [a for a in args if a is not type(None)]
        return parse_value(rest[0], text) if len(rest) == 1 else _json(text)
    if tp is bool:
        if text.lower() in _TRUE + _FALSE:
            return text.lower() in _TRUE
        raise ValueError(f"{text!r} is not true or false")
    if tp in (int, float, str):
        try:
            return tp(text)
        except ValueError:
            article = "an" if tp is int else "a"
            raise ValueError(f"{text!r} is not {article} {tp.__name__}") from None
    if origin is tuple:
        items = _json(text) if text.lstrip().startswith("[") else (
            [s.strip() for s in text.split(",")] if text.strip() else [])
        if not isinstance(items, list):
            raise ValueError(f"{text!r} is not a list (write a,b or a JSON list)")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(args[0], x) for x in items)
        if args and len(items) != len(args):
            raise ValueError(f"{text!r}: expected {len(args)} values, got {len(items)}")
        return tuple(_coerce(t, x) for t, x in zip(args, items, strict=False))
    return _json(text)


def _coerce(tp, x):
    """An element already read (from JSON or a comma list) as type ``tp``."""
    if isinstance(x, str):
        return parse_value(tp, x)
    if typing.get_origin(tp) is tuple and isinstance(x, list):
        return parse_value(tp, json.dumps(x))
    if tp is float and isinstance(x, int) and not isinstance(x, bool):
        return float(x)
    return x


def _json(text: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def field_types(cls) -> dict:
    """``{field name: resolved type}`` of a dataclass."""
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def parse_overrides(cls, items, what: str = "config") -> dict:
    """``{field: value}`` from ``"field=value"`` strings, each value read as its field's type.

    Args:
      cls: the config dataclass (``TrainConfig``, ``DataConfig``, ``TrialSetConfig``, ...).
      items: ``"field=value"`` strings (a later item for the same field wins).
      what: the config's name in messages (``"train config"``).

    Raises:
      KeyError: an unknown field (with a did-you-mean); ValueError: a malformed item/value.
    """
    fields = field_types(cls)
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep:
            raise ValueError(f"override {item!r}: expected field=value")
        if key not in fields:
            raise KeyError(f"unknown {what} field {key!r}{did_you_mean(key, fields)}")
        try:
            out[key] = parse_value(fields[key], text)
        except ValueError as e:
            raise ValueError(f"override {item!r}: {key} takes {_form(fields[key])} ({e})") from None
    return out


def _form(tp) -> str:
    """How a value of ``tp`` is written, for messages (``bool`` -> ``true or false``)."""
    if tp is bool:
        return "true or false"
    name = getattr(tp, "__name__", None)
    return name if name and not typing.get_args(tp) else str(tp).replace("typing.", "")
