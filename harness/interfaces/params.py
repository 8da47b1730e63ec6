"""Typed, range-checked parameters shared by every extension (stressors, backbones, guards).

An extension declares its parameters as a frozen dataclass whose fields are made with `param(...)`:

    @dataclass(frozen=True)
    class BurstParams:
        burst_p: float = param(0.1, lo=0.0, hi=1.0, help="probability an action is replaced")
        axes: tuple[int, ...] = param((0, 1, 2), lo=0, hi=6, help="action axes touched")

`parse_params(BurstParams, {"burst_p": "0.2"}, owner="action")` converts the user's strings, checks ranges and
names, and raises one `UsageError` that names the parameter and its range, for example
`action.burst_p=1.5: must be in [0, 1]`. Every extension, ours or a third party's, gets the same errors.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any

from harness.errors import UsageError, did_you_mean


def param(
    default: Any,
    *,
    lo: float | None = None,
    hi: float | None = None,
    choices: tuple[Any, ...] | None = None,
    help: str = "",
    aliases: tuple[str, ...] = (),
) -> Any:
    """A dataclass field with a documented range (inclusive) or set of choices. `aliases`: earlier names of the
    parameter that users may still give (commands written before a rename keep working)."""
    metadata = {"lo": lo, "hi": hi, "choices": choices, "help": help, "aliases": tuple(aliases)}
    if isinstance(default, (list, dict, set)):
        raise TypeError("parameter defaults must be immutable; use a tuple")
    return dataclasses.field(default=default, metadata=metadata)


def _field_types(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _describe_range(meta: Mapping[str, Any]) -> str:
    if meta.get("choices"):
        return "one of " + ", ".join(str(c) for c in meta["choices"])
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and hi is not None:
        return f"in [{_fmt(lo)}, {_fmt(hi)}]"
    if lo is not None:
        return f">= {_fmt(lo)}"
    if hi is not None:
        return f"<= {_fmt(hi)}"
    return "any value"


def _fmt(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else str(x)


def describe(cls: type) -> list[tuple[str, str, Any, str, str]]:
    """(name, type, default, range, help) for each parameter: what `rcrm-harness list` prints."""
    hints = _field_types(cls)
    rows = []
    for f in dataclasses.fields(cls):
        text = f.metadata.get("help", "")
        if f.metadata.get("aliases"):
            text += f" (also accepted as {', '.join(f.metadata['aliases'])})"
        rows.append((f.name, _type_name(hints[f.name]), f.default, _describe_range(f.metadata), text))
    return rows


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _convert_scalar(raw: Any, tp: type, where: str) -> Any:
    if tp is bool:
        if isinstance(raw, bool):
            return raw
        text = str(raw).strip().lower()
        if text in ("1", "true", "yes", "on"):
            return True
        if text in ("0", "false", "no", "off"):
            return False
        raise UsageError(f"{where}: expected true or false")
    if tp is int:
        if isinstance(raw, bool):
            raise UsageError(f"{where}: expected an integer")
        if isinstance(raw, int):
            return raw
        try:
            as_float = float(str(raw).strip())
        except ValueError:
            raise UsageError(f"{where}: expected an integer") from None
        if not as_float.is_integer():
            raise UsageError(f"{where}: expected an integer")
        return int(as_float)
    if tp is float:
        if isinstance(raw, bool):
            raise UsageError(f"{where}: expected a number")
        try:
            value = float(str(raw).strip()) if not isinstance(raw, (int, float)) else float(raw)
        except ValueError:
            raise UsageError(f"{where}: expected a number") from None
        if not math.isfinite(value):
            raise UsageError(f"{where}: expected a finite number")
        return value
    if tp is str:
        return str(raw)
    raise TypeError(f"unsupported parameter type {tp!r}")


def _convert(raw: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if origin is tuple:
        (inner, *rest) = typing.get_args(tp)
        if isinstance(raw, str):
            parts = [p for p in raw.replace(";", ",").split(",") if p.strip() != ""]
        elif isinstance(raw, (tuple, list)):
            parts = list(raw)
        else:
            parts = [raw]
        return tuple(_convert_scalar(p, inner, where) for p in parts)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if raw is None or (isinstance(raw, str) and raw.strip().lower() in ("none", "")):
            return None
        return _convert(raw, args[0], where)
    return _convert_scalar(raw, tp, where)


def _check_range(value: Any, meta: Mapping[str, Any], where: str) -> None:
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if v is None:
            continue
        choices = meta.get("choices")
        if choices and v not in choices:
            raise UsageError(f"{where}: must be {_describe_range(meta)}")
        lo, hi = meta.get("lo"), meta.get("hi")
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise UsageError(f"{where}: must be {_describe_range(meta)}")


def parse_params(cls: type, raw: Mapping[str, Any], *, owner: str, base: Any = None) -> Any:
    """Build a `cls` instance from user strings (or values), starting from `base` (default: class defaults).

    Unknown names, wrong types and out-of-range values raise `UsageError` naming `owner.name=value` and the range.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = _field_types(cls)
    start = base if base is not None else cls()
    values = {name: getattr(start, name) for name in fields}
    renamed = {alias: f.name for f in fields.values() for alias in f.metadata.get("aliases", ())}
    for typed, value in raw.items():
        name = typed
        if name in renamed:
            field_name = renamed[name]
            if field_name in raw:
                raise UsageError(f"{owner}.{name}: {name} is the earlier name of {field_name}; give only {field_name}")
            name = field_name
        if name not in fields:
            known = ", ".join(sorted(fields)) or "none"
            raise UsageError(
                f"{owner}.{name}: unknown parameter.{did_you_mean(name, fields)} Parameters of {owner}: {known}"
            )
        where = f"{owner}.{typed}={value}"
        try:
            converted = _convert(value, hints[name], where)
        except UsageError as exc:
            # A wrong type names the range too, so one message says everything the user needs.
            allowed = _describe_range(fields[name].metadata)
            raise UsageError(f"{exc} {allowed}" if allowed != "any value" else str(exc)) from None
        _check_range(converted, fields[name].metadata, where)
        values[name] = converted
    return cls(**values)


def validate_defaults(cls: type, owner: str) -> None:
    """Raise TypeError when a parameter dataclass is malformed or its own defaults break its ranges."""
    if not (dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen):  # type: ignore[attr-defined]
        raise TypeError(f"{owner}: parameters must be a frozen dataclass")
    hints = _field_types(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    for f in dataclasses.fields(cls):
        if f.default is dataclasses.MISSING:
            raise TypeError(f"{owner}.{f.name}: every parameter needs a default")
        clash = names.intersection(f.metadata.get("aliases", ()))
        if clash:
            raise TypeError(f"{owner}.{f.name}: alias {sorted(clash)[0]!r} is another parameter's name")
        try:
            _check_range(_convert(f.default, hints[f.name], f"{owner}.{f.name}"), f.metadata, f"{owner}.{f.name}")
        except UsageError as exc:
            raise TypeError(f"default breaks its own range: {exc}") from None


def as_dict(params: Any) -> dict[str, Any]:
    """Resolved parameters as JSON-ready values (tuples become lists)."""
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(params).items()}


@dataclasses.dataclass(frozen=True)
class NoParams:
    """For extensions that take no parameters."""


def split_assignments(items: list[str] | None, *, flag: str) -> dict[str, str]:
    """Parse `["a=1", "b=2"]` from a repeated `--flag key=value` option."""
    out: dict[str, str] = {}
    for item in items or []:
        if "=" not in item:
            raise UsageError(f"{flag} {item!r}: expected key=value")
        key, value = item.split("=", 1)
        if not key.strip():
            raise UsageError(f"{flag} {item!r}: expected key=value")
        out[key.strip()] = value.strip()
    return out
