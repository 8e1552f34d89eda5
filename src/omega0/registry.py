"""Named registries (presets, tasks, embodiments): look a name up, or say which name was meant."""

from __future__ import annotations

import difflib
from collections.abc import Iterable, Mapping
from typing import TypeVar

T = TypeVar("T")


def unknown_name(what: str, name: str, known: Iterable[str], error: type[Exception] = KeyError) -> Exception:
    """The error for an unknown `name` among `known`, suggesting the closest one."""
    known = sorted(known)
    close = difflib.get_close_matches(name, known, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return error(f"unknown {what} {name!r}{hint}; known: {known}")


def lookup(registry: Mapping[str, T], name: str, what: str) -> T:
    """`registry[name]`, or a KeyError that names the closest known entry."""
    try:
        return registry[name]
    except KeyError:
        raise unknown_name(what, name, registry) from None
