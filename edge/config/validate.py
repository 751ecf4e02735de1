"""Validation that reports every problem in a config, each with its key path and reason.

msgspec stops at the first error; an installer fixing a vehicle file wants all of them at once, so the raw
TOML tree is walked against the schema's type information first, then the cross-references are checked.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import msgspec.inspect as mi


@dataclass(frozen=True)
class Problem:
    """One problem in a config file: where (a dotted key path) and why."""

    key: str
    reason: str

    def __str__(self) -> str:
        return f"{self.key or '<root>'}: {self.reason}"


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _kind(value: Any) -> str:
    return {bool: "boolean", int: "integer", float: "float", str: "string", list: "array", dict: "table"}.get(
        type(value), type(value).__name__
    )


def _describe(t: mi.Type) -> str:
    if isinstance(t, mi.IntType):
        return "an integer"
    if isinstance(t, mi.FloatType):
        return "a number"
    if isinstance(t, mi.StrType):
        return "a string"
    if isinstance(t, mi.BoolType):
        return "true or false"
    if isinstance(t, mi.LiteralType):
        return "one of " + ", ".join(repr(v) for v in t.values)
    if isinstance(t, mi.ListType | mi.VarTupleType):
        return "an array"
    if isinstance(t, mi.TupleType):
        return f"an array of {len(t.item_types)} values"
    if isinstance(t, mi.DictType | mi.StructType):
        return "a table"
    if isinstance(t, mi.UnionType):
        return " or ".join(_describe(x) for x in t.types if not isinstance(x, mi.NoneType))
    return str(t)


def check_value(t: mi.Type, value: Any, path: str, out: list[Problem]) -> None:
    """Append every problem of ``value`` against type ``t`` to ``out``."""
    if isinstance(t, mi.UnionType):
        options = [x for x in t.types if not isinstance(x, mi.NoneType)]
        trials: list[list[Problem]] = [[Problem(path, "must not be set")]] if not options else []
        for opt in options:
            sub: list[Problem] = []
            check_value(opt, value, path, sub)
            if not sub:
                return
            trials.append(sub)
        best = trials[0]
        for trial in trials[1:]:
            if len(trial) < len(best):
                best = trial
        out.extend(best)
        return
    if isinstance(t, mi.AnyType):
        return
    if isinstance(t, mi.BoolType):
        if not isinstance(value, bool):
            out.append(Problem(path, f"expected true or false, got {_kind(value)} {value!r}"))
        return
    if isinstance(t, mi.IntType):
        if isinstance(value, bool) or not isinstance(value, int):
            out.append(Problem(path, f"expected an integer, got {_kind(value)} {value!r}"))
        return
    if isinstance(t, mi.FloatType):
        if isinstance(value, bool) or not isinstance(value, int | float):
            out.append(Problem(path, f"expected a number, got {_kind(value)} {value!r}"))
        return
    if isinstance(t, mi.StrType):
        if not isinstance(value, str):
            out.append(Problem(path, f"expected a string, got {_kind(value)} {value!r}"))
        return
    if isinstance(t, mi.LiteralType):
        if value not in t.values or isinstance(value, bool):
            out.append(Problem(path, f"expected {_describe(t)}, got {value!r}"))
        return
    if isinstance(t, mi.ListType | mi.VarTupleType):
        if not isinstance(value, list):
            out.append(Problem(path, f"expected an array, got {_kind(value)}"))
            return
        for i, item in enumerate(value):
            check_value(t.item_type, item, _join(path, i), out)
        return
    if isinstance(t, mi.TupleType):
        if not isinstance(value, list) or len(value) != len(t.item_types):
            out.append(Problem(path, f"expected an array of {len(t.item_types)} values, got {value!r}"))
            return
        for i, (it, item) in enumerate(zip(t.item_types, value, strict=True)):
            check_value(it, item, _join(path, i), out)
        return
    if isinstance(t, mi.DictType):
        if not isinstance(value, dict):
            out.append(Problem(path, f"expected a table, got {_kind(value)}"))
            return
        for k, v in value.items():
            check_value(t.value_type, v, _join(path, k), out)
        return
    if isinstance(t, mi.StructType):
        if not isinstance(value, dict):
            out.append(Problem(path, f"expected a table, got {_kind(value)}"))
            return
        known = {f.encode_name: f for f in t.fields}
        for k in value:
            if k not in known:
                out.append(Problem(_join(path, k), f"unknown key (known keys: {', '.join(sorted(known))})"))
        for name, f in known.items():
            if name in value:
                check_value(f.type, value[name], _join(path, name), out)
            elif f.required:
                out.append(Problem(_join(path, name), f"missing (required: {_describe(f.type)})"))
        return
    raise TypeError(f"config schema uses an unsupported type {t!r}")  # a bug in the schema, not in the file
