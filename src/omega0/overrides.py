"""Typed `KEY=VALUE` overrides of frozen config dataclasses, and the one coercion of a field's value.

    parse_overrides(["lr=1e-4", "betas=0.9,0.99"], TrainConfig)  -> {"lr": 0.0001, "betas": (0.9, 0.99)}
    parse_overrides(["dit.depth=4", "use_state=false"], Omega0Config) -> {"dit.depth": 4, "use_state": False}

A key names a field of the schema (a dataclass type); a dotted key a field of one of its nested
dataclass fields (`dit.depth`, `encoders.vlm.path`). Every value is typed by `coerce` against the
field's annotation, the one function that does so: for command-line text ("4", "1e3", "true",
"none", "a,b", a JSON list) and for the JSON values of a stored config (`from_dict`) alike. A bad
key or value is one `OverrideError` (a ValueError) naming the key and the type it expects.
`format_value` writes a value back as the text `coerce` reads (for a command to print).
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import json
import types
import typing
from collections.abc import Iterable, Mapping

_NONE_WORDS = ("none", "null", "")
_TRUE_WORDS = ("1", "true", "yes", "on")
_FALSE_WORDS = ("0", "false", "no", "off")


class OverrideError(ValueError):
    """A config key or value that does not fit the config's fields (names the key and the expected type)."""


def split_override(item: str) -> tuple[str, str]:
    """"lr=1e-4" -> ("lr", "1e-4"); a leading "--" on the key is dropped ("--steps=7")."""
    if not isinstance(item, str) or "=" not in item:
        raise OverrideError(f"override {item!r} is not of the form KEY=VALUE")
    key, text = item.split("=", 1)
    key = key.strip().lstrip("-")
    if not key:
        raise OverrideError(f"override {item!r} has an empty key")
    return key, text


def parse_overrides(items: Iterable[str] | Mapping[str, object], schema: type, *,
                    prefix: str = "") -> dict[str, object]:
    """`KEY=VALUE` strings (or a {key: value} mapping) -> {key: value typed against `schema`'s field}.

    Dotted keys reach nested dataclass fields; a later key wins over an earlier one. `prefix` is how
    the keys were written where they came from ("model."), for the error messages.
    """
    pairs = items.items() if isinstance(items, Mapping) else (split_override(i) for i in items)
    out: dict[str, object] = {}
    for key, value in pairs:
        out[key] = coerce(value, field_type(schema, key, prefix=prefix), prefix + key)
    return out


def field_type(schema: type, key: str, *, prefix: str = ""):
    """The annotation of the (dotted) field `key` of dataclass `schema`; unknown keys say what was meant."""
    tp: object = schema
    for i, part in enumerate(key.split(".")):
        if not (isinstance(tp, type) and dataclasses.is_dataclass(tp)):
            head = ".".join(key.split(".")[:i])
            raise OverrideError(f"{prefix}{key}: {prefix}{head} is {type_name(tp)} and has no field {part!r}")
        hints = _field_hints(tp)
        if part not in hints:
            close = difflib.get_close_matches(part, list(hints), n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise OverrideError(f"{prefix}{key}: unknown {tp.__name__} field {part!r}{hint}")
        tp = hints[part]
    return tp


@functools.cache
def _field_hints(tp: type) -> dict[str, object]:
    hints = typing.get_type_hints(tp)
    return {f.name: hints[f.name] for f in dataclasses.fields(tp)}


def coerce(value, tp, key: str):
    """`value` (command-line text or a JSON value) as a value of the annotation `tp`, or an OverrideError."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return _coerce_union(value, tp, key)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if isinstance(value, Mapping):
            return from_dict(tp, value, key)
        raise OverrideError(f"{key}: expected {tp.__name__} (its fields are set as {key}.FIELD=VALUE), "
                            f"got {value!r}")
    if origin is tuple:
        return _coerce_tuple(value, tp, key)
    scalar = _SCALARS.get(tp)
    if scalar is None:
        return value  # typing.Any and other annotations: as given
    out = scalar(value)
    if out is _BAD:
        raise OverrideError(f"{key}: expected {type_name(tp)}, got {value!r}")
    return out


_BAD = object()


def _to_bool(value):
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in _TRUE_WORDS + _FALSE_WORDS:
        return value.strip().lower() in _TRUE_WORDS
    return _BAD


def _to_int(value):
    if isinstance(value, int) and not isinstance(value, bool):
        return value
    if isinstance(value, str):
        try:
            return int(value)
        except ValueError:
            try:
                f = float(value)  # "1e3"
            except ValueError:
                return _BAD
            return int(f) if f.is_integer() else _BAD
    return _BAD


def _to_float(value):
    if isinstance(value, int | float) and not isinstance(value, bool):
        return value  # a stored int stays as stored (configs hash their to_dict())
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return _BAD
    return _BAD


def _to_str(value):
    return value if isinstance(value, str) else _BAD


_SCALARS = {bool: _to_bool, int: _to_int, float: _to_float, str: _to_str}


def _coerce_union(value, tp, key: str):
    args = typing.get_args(tp)
    if type(None) in args and (value is None or (isinstance(value, str) and value.strip().lower() in _NONE_WORDS)):
        return None
    inner = [a for a in args if a is not type(None)]
    if len(inner) != 1:
        raise OverrideError(f"{key}: a field of type {tp} cannot be set here")
    try:
        return coerce(value, inner[0], key)
    except OverrideError:
        raise OverrideError(f"{key}: expected {type_name(tp)}, got {value!r}") from None


def _coerce_tuple(value, tp, key: str):
    args = typing.get_args(tp)
    homogeneous = not args or (len(args) == 2 and args[1] is Ellipsis)
    given = value
    if isinstance(value, str):
        text = value.strip()
        if text.startswith("["):  # a JSON list: tuples of tuples, or items with commas
            try:
                value = json.loads(text)
            except json.JSONDecodeError:
                raise OverrideError(f"{key}: expected {type_name(tp)}, got {value!r} (not a JSON list)") from None
        else:
            value = [p.strip() for p in text.split(",") if p.strip()]
    if not isinstance(value, list | tuple) or (not homogeneous and len(value) != len(args)):
        raise OverrideError(f"{key}: expected {type_name(tp)}, got {given!r}")
    item_types = [args[0] if args else typing.Any] * len(value) if homogeneous else list(args)
    try:
        return tuple(coerce(v, t, key) for v, t in zip(value, item_types, strict=True))
    except OverrideError:
        raise OverrideError(f"{key}: expected {type_name(tp)}, got {given!r}") from None


def type_name(tp) -> str:
    """What a value of annotation `tp` is, in words ("int or none", "a tuple of float (comma-separated)")."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("none" if a is type(None) else type_name(a) for a in args)
    if origin is tuple:
        if not args or (len(args) == 2 and args[1] is Ellipsis):
            inner = args[0] if args else typing.Any
            nested = typing.get_origin(inner) is tuple
            return f"a tuple of {type_name(inner)} ({'a JSON list' if nested else 'comma-separated'})"
        return f"a tuple ({', '.join(type_name(a) for a in args)})"
    if tp is bool:
        return "bool (true/false)"
    return getattr(tp, "__name__", str(tp))


def from_dict(tp: type, data, where: str):
    """A config dataclass from its to_dict() form (a stored config.json): every field coerced to its type."""
    if not isinstance(data, Mapping):
        raise OverrideError(f"{where}: expected an object, got {type(data).__name__}")
    hints = _field_hints(tp)
    unknown = sorted(set(data) - set(hints))
    if unknown:
        raise OverrideError(f"{where}: unknown fields {unknown}")
    return tp(**{name: coerce(value, hints[name], f"{where}.{name}") for name, value in data.items()})


def format_value(value) -> str:
    """The command-line text that `coerce` reads back as `value` (tuples comma-separated, or JSON)."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, tuple | list):
        if any(isinstance(v, tuple | list) or (isinstance(v, str) and ("," in v or v != v.strip() or not v))
               for v in value):
            return json.dumps(value)
        return ",".join(format_value(v) for v in value)
    if isinstance(value, float):
        return repr(value)
    return str(value)
