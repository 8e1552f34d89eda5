"""omega0.overrides: KEY=VALUE strings typed against a dataclass's fields, and the one coercion."""

from __future__ import annotations

from dataclasses import dataclass, field

import pytest

from omega0.overrides import OverrideError, coerce, format_value, from_dict, parse_overrides


@dataclass(frozen=True)
class Inner:
    depth: int = 2
    ratio: float = 1.0


@dataclass(frozen=True)
class Outer:
    name: str = "x"
    on: bool = True
    steps: int = 1
    lr: float = 1e-3
    path: str | None = None
    cap: int | None = None
    betas: tuple[float, ...] = (0.9, 0.95)
    views: tuple[str, ...] = ()
    pairs: tuple[tuple[str, str], ...] = ()
    inner: Inner = field(default_factory=Inner)


def test_values_are_typed_against_their_fields():
    got = parse_overrides(["name=y", "on=false", "steps=1e3", "lr=3e-4", "path=none", "cap=7", "betas=0.8,0.9",
                           "views=a,b", "--inner.depth=4", 'pairs=[["a b", "c"]]'], Outer)
    assert got == {"name": "y", "on": False, "steps": 1000, "lr": 3e-4, "path": None, "cap": 7, "betas": (0.8, 0.9),
                   "views": ("a", "b"), "inner.depth": 4, "pairs": (("a b", "c"),)}
    assert type(got["steps"]) is int and type(got["betas"][0]) is float
    assert parse_overrides(["steps=1", "steps=2"], Outer) == {"steps": 2}  # a later key wins


@pytest.mark.parametrize(("item", "message"), [
    ("stpes=3", "stpes: unknown Outer field 'stpes' (did you mean 'steps'?)"),
    ("inner.dpth=3", "model.inner.dpth: unknown Inner field 'dpth' (did you mean 'depth'?)"),
    ("steps.x=3", "model.steps.x: model.steps is int and has no field 'x'"),
    ("steps=many", "model.steps: expected int, got 'many'"),
    ("steps=1.5", "model.steps: expected int, got '1.5'"),
    ("on=maybe", "model.on: expected bool (true/false), got 'maybe'"),
    ("cap=x", "model.cap: expected int or none, got 'x'"),
    ("betas=a,b", "model.betas: expected a tuple of float (comma-separated), got 'a,b'"),
    ("inner.depth=deep", "model.inner.depth: expected int, got 'deep'"),
    ("inner=3", "model.inner: expected Inner (its fields are set as model.inner.FIELD=VALUE)"),
    ("steps", "override 'steps' is not of the form KEY=VALUE"),
    ("=3", "has an empty key"),
])
def test_a_bad_key_or_value_is_one_error_naming_the_key_and_the_type(item, message):
    prefix = "" if item.startswith("stpes") else "model."
    with pytest.raises(OverrideError) as err:
        parse_overrides([item], Outer, prefix=prefix)
    assert message in str(err.value)
    assert isinstance(err.value, ValueError) and "\n" not in str(err.value)


def test_stored_json_values_go_through_the_same_coercion():
    cfg = from_dict(Outer, {"betas": [0.5, 0.6], "pairs": [["a", "b"]], "inner": {"depth": 3}, "lr": 1}, "Outer")
    assert cfg.betas == (0.5, 0.6) and cfg.pairs == (("a", "b"),) and cfg.inner == Inner(depth=3)
    assert cfg.lr == 1 and type(cfg.lr) is int  # a stored number stays as stored (configs hash their to_dict())
    with pytest.raises(OverrideError, match=r"Outer: unknown fields \['bogus'\]"):
        from_dict(Outer, {"bogus": 1}, "Outer")
    with pytest.raises(OverrideError, match="Outer.steps: expected int, got True"):
        from_dict(Outer, {"steps": True}, "Outer")
    assert parse_overrides({"inner.depth": 5, "views": ["v"]}, Outer) == {"inner.depth": 5, "views": ("v",)}


@pytest.mark.parametrize("value", [None, True, False, 3, 2.5e-05, "a", (0.9, 0.95), ("a", "b"), (("a b", "c"),),
                                   ("x,y",)])
def test_format_value_is_read_back_as_the_value(value):
    tp = {type(None): int | None, bool: bool, int: int, float: float, str: str}.get(type(value))
    if tp is None:
        tp = tuple[tuple[str, str], ...] if isinstance(value[0], tuple) else (
            tuple[float, ...] if isinstance(value[0], float) else tuple[str, ...])
    assert coerce(format_value(value), tp, "k") == value
