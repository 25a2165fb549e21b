"""Configuration fields validated from their metadata: one validator for every config dataclass.

A field says what it accepts in its metadata, and `validate(config)` (called from a config's
`__post_init__`) checks it, so the Python API and the command line refuse the same values with
the same message; the command line reads the same metadata for its options (`marxbot_cli`).

Metadata keys (all optional but `help`):

* `help`: one line for people; `group`: the `--help` section it is listed under;
* `choices`: the values allowed, or a function that returns them (a registry's `names`, read
  when a value is checked, so that what is registered later counts); `retired`: {value: what
  replaced it}, values removed since;
* `low` / `high`: inclusive bounds, `above` / `below`: exclusive ones (numbers);
* `what`: the noun of the error message ("a probability"; for choices, what a value is);
  `finite`: False to allow inf.

The field's annotation gives its kind: int, float, bool, str, a tuple of floats, or None with
it (`int | None`: None passes). Floats accept ints and are stored as floats.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import types
import typing
from collections.abc import Mapping
from typing import Any

import numpy as np


def choices(meta: Mapping[str, Any]) -> tuple | None:
    """The values a field allows now (None: any)."""
    allowed = meta.get("choices")
    return tuple(allowed()) if callable(allowed) else None if allowed is None else tuple(allowed)


def scalar_type(kind: Any) -> tuple[Any, bool]:
    """The type of an annotation and whether None is allowed (`int | None`)."""
    if isinstance(kind, types.UnionType) or typing.get_origin(kind) is typing.Union:
        args = [a for a in typing.get_args(kind) if a is not type(None)]
        return args[0], len(args) < len(typing.get_args(kind))
    return kind, False


def _bounds(meta: Mapping[str, Any]) -> str:
    low, high = meta.get("low", meta.get("above")), meta.get("high", meta.get("below"))
    if low is not None and high is not None:
        left, right = "[" if "low" in meta else "(", "]" if "high" in meta else ")"
        return f"in {left}{low:g}, {high:g}{right}"
    if low is not None:
        return f"{'>=' if 'low' in meta else '>'} {low:g}"
    if high is not None:
        return f"{'<=' if 'high' in meta else '<'} {high:g}"
    return ""


def _integer_noun(meta: Mapping[str, Any]) -> str:
    return f"an integer {_bounds(meta)}".rstrip()


def _in_bounds(x: float, meta: Mapping[str, Any]) -> bool:
    return not (
        ("low" in meta and not x >= meta["low"])
        or ("high" in meta and not x <= meta["high"])
        or ("above" in meta and not x > meta["above"])
        or ("below" in meta and not x < meta["below"])
    )


def check_value(name: str, value: Any, kind: Any, meta: Mapping[str, Any]) -> Any:
    """`value` as field `name` stores it, or a ValueError naming the field and what it takes."""
    retired = meta.get("retired", {})
    if isinstance(value, str) and value in retired:
        raise ValueError(f"{name} {value!r} was removed: {retired[value]}")
    allowed = choices(meta)
    if allowed is not None and value not in allowed:
        listed = ", ".join(map(str, allowed))
        raise ValueError(f"unknown {meta.get('what', name)} {value!r}: choose one of {listed}")
    if kind is bool:
        if not isinstance(value, bool | np.bool_):
            raise ValueError(f"{name} must be a bool, got {value!r}")
        return bool(value)
    if kind is int:
        noun = meta.get("what") or _integer_noun(meta)
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise ValueError(f"{name} must be {noun}, got {value!r}")
        if not _in_bounds(value, meta):
            raise ValueError(f"{name} must be {noun}, got {value!r}")
        return int(value)
    if kind is float:
        finite = meta.get("finite", True)
        noun = meta.get("what") or ("a finite number" if finite else "a number")
        rule = f"{noun} {_bounds(meta)}".rstrip()
        if isinstance(value, bool) or not isinstance(value, int | float | np.number):
            raise ValueError(f"{name} must be {rule}, got {value!r}")
        x = float(value)
        if math.isnan(x) or (finite and math.isinf(x)) or not _in_bounds(x, meta):
            raise ValueError(f"{name} must be {rule}, got {value!r}")
        return x
    return value


@functools.cache
def _field_kinds(cls: type) -> dict[str, tuple[Any, bool]]:
    """Each field's type and whether None is allowed, from the annotations (resolved once per
    class: resolving them is most of a validation's cost)."""
    hints = typing.get_type_hints(cls)
    return {f.name: scalar_type(hints[f.name]) for f in dataclasses.fields(cls)}


def validate(
    config: Any, *, owner: str = "", rules: Mapping[str, Mapping[str, Any]] | None = None
) -> None:
    """Check and normalise, in place, every field of the frozen dataclass `config` whose
    metadata (or entry in `rules`, for a dataclass whose fields are plain defaults) or
    annotation says what it takes; nested dataclasses check themselves. `owner` prefixes the
    field's name in messages ("PlannerConfig.")."""
    kinds = _field_kinds(type(config))
    for f in dataclasses.fields(config):
        meta = {**f.metadata, **(rules or {}).get(f.name, {})}
        kind, optional = kinds[f.name]
        value = getattr(config, f.name)
        if (value is None and optional) or dataclasses.is_dataclass(kind):
            continue
        if kind not in (bool, int, float) and not ({"choices", "retired"} & set(meta)):
            continue
        checked = check_value(owner + f.name, value, kind, meta)
        if checked is not value:
            object.__setattr__(config, f.name, checked)
