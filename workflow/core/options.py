"""Typed stage parameters: dataclasses with defaults, ranges and help, validated from YAML.

A stage declares its parameters as a frozen dataclass whose fields are made with :func:`param`::

    @dataclass(frozen=True)
    class MatchParams:
        window_px: int = param(7, "window side length", min=1, max=63, odd=True)
        cost: str = param("zncc", "matching cost", choices=("sad", "ssd", "zncc"))

Units go in the names (``_px``, ``_mm``, ``_deg``). :func:`params_from_mapping` turns a YAML
mapping into an instance, rejecting unknown keys (with a did-you-mean), wrong types and
out-of-range values with one-line :class:`~workflow.core.errors.ConfigError` messages that carry the
file and line.

One declaration per parameter: the options dataclass of a core algorithm (``FillOptions``,
``FuseOptions`` ...) *is* the stage's parameter class (or its base, when the stage adds a few keys
of its own), so defaults, bounds and help live in one place. Fields made with
``param(..., internal=True)`` are documented tuning constants of the algorithm that projects do not
set: they are no YAML keys (unknown to :func:`params_from_mapping`, left out of
:func:`describe_params` and of :func:`params_to_dict`, hence of cache keys).
:func:`override` declares a nullable stage key that overrides one option of a core dataclass,
taking its bounds and help from there.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import MISSING, dataclass, field, fields
from typing import Any

from .errors import ConfigError, did_you_mean


def param(default: Any, help: str, *, min: float | None = None, max: float | None = None,
          choices: tuple | None = None, odd: bool = False, length: int | None = None,
          nullable: bool = False, internal: bool = False) -> Any:
    """Declare a stage parameter (a dataclass field with validation metadata).

    Parameters
    ----------
    default : the default value (lists are stored as tuples).
    help : one sentence for the reference docs; state the unit.
    min, max : inclusive numeric bounds (applied to each element of a sequence).
    choices : allowed values.
    odd : integer must be odd (window sizes).
    length : exact length for sequence parameters.
    nullable : ``None`` (YAML ``null``) is accepted.
    internal : a documented constant of the algorithm, not a YAML key (see the module docstring).
    """
    meta = dict(help=help, min=min, max=max, choices=choices, odd=odd, length=length,
                nullable=nullable, internal=internal)
    if isinstance(default, list):
        default = tuple(default)
    return field(default=default, metadata=meta)


def override(cls, name: str, prefix: str = "") -> Any:
    """A nullable parameter (default ``None``) overriding option ``name`` of dataclass ``cls``.

    Bounds and choices come from ``cls``'s field; the help is ``prefix`` + its help. ``None``
    keeps the value chosen elsewhere (e.g. by a named method's preset).
    """
    meta = next(f.metadata for f in fields(cls) if f.name == name)
    return field(default=None, metadata={**meta, "help": prefix + meta["help"], "nullable": True,
                                         "internal": False})


def yaml_fields(cls) -> list:
    """The fields of a params dataclass that are YAML keys (not ``internal``)."""
    return [f for f in fields(cls) if not f.metadata.get("internal")]


def check_bounds(obj) -> str | None:
    """``"name: problem (got value)"`` for the first field of ``obj`` outside its declared type,
    bounds or choices, or None (for options built in code, which skip
    :func:`params_from_mapping`)."""
    hints = _resolve_types(type(obj))
    for f in fields(obj):
        value = getattr(obj, f.name)
        if type(value).__module__ == "numpy" and getattr(value, "ndim", None) == 0:
            value = value.item()               # a numpy scalar counts as the Python number
        try:
            coerce_value(value, hints[f.name], f.metadata, where={})
        except ConfigError as exc:
            return f"{f.name} {exc.raw_message}"
    return None


def _type_name(tp) -> str:
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if args and type(None) in typing.get_args(tp):
        return _type_name(args[0]) + " or null"
    if typing.get_origin(tp) in (tuple, list):
        return "list of " + (_type_name(args[0]) if args else "values")
    return getattr(tp, "__name__", str(tp).replace("typing.", ""))


def _resolve_types(cls) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def coerce_value(value: Any, tp: Any, meta: dict, *, where: dict) -> Any:
    """Check and coerce one value against a type annotation and metadata.

    ``where`` holds ``path``, ``line`` and ``key`` for error messages.
    """
    def fail(problem: str, fix: str):
        raise ConfigError(f"{problem} (got {value!r})", fix=fix, **where)

    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if value is None:
        if meta.get("nullable") or (origin is typing.Union and type(None) in args):
            return None
        fail("must not be empty", "give a value or remove the key to use the default")
    if origin is typing.Union or (origin is not None and str(origin) == "<class 'types.UnionType'>"):
        inner = [a for a in args if a is not type(None)]
        tp = inner[0]
        origin = typing.get_origin(tp)
        args = typing.get_args(tp)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            fail("must be a list", "write it as [a, b, ...]")
        elem_tp = args[0] if args else Any
        n = meta.get("length")
        if n is not None and len(value) != n:
            fail(f"must have {n} elements", f"give exactly {n} values")
        return tuple(coerce_value(v, elem_tp, {**meta, "length": None}, where=where) for v in value)
    if tp is bool:
        if not isinstance(value, bool):
            fail("must be true or false", "write true or false")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                value = int(value)
            else:
                fail("must be an integer", "write a whole number")
        if meta.get("odd") and value % 2 == 0:
            fail("must be odd", f"use {value + 1} or {value - 1}")
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail("must be a number", "write a number such as 1.5")
        try:
            value = float(value)
        except OverflowError:
            fail("is too large", "write a number such as 1.5")
        if not math.isfinite(value):  # .nan would pass every range check below
            fail("must be a finite number", "write a number such as 1.5 (not .nan or .inf)")
    elif tp is str:
        if not isinstance(value, str):
            fail("must be a string", "quote the value")
    if meta.get("choices") is not None and value not in meta["choices"]:
        choices = meta["choices"]
        hint = did_you_mean(value, choices) if isinstance(value, str) else ""
        fail("must be one of " + ", ".join(map(str, choices)),
             hint if hint.startswith("did") else "pick one of the listed values")
    lo, hi = meta.get("min"), meta.get("max")
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        if lo is not None and value < lo:
            fail(f"must be >= {lo}", f"use a value in [{lo}, {hi if hi is not None else 'inf'}]")
        if hi is not None and value > hi:
            fail(f"must be <= {hi}", f"use a value in [{lo if lo is not None else '-inf'}, {hi}]")
    return value


def params_from_mapping(cls, data: Any, *, path: str | None = None, key: str = "",
                        lines: dict | None = None, base_line: int | None = None):
    """Build a params dataclass ``cls`` from a YAML mapping, validating every key.

    Parameters
    ----------
    cls : a dataclass type whose fields were declared with :func:`param`.
    data : the mapping (or ``None`` for all defaults).
    path : the file the mapping came from (for messages).
    key : dotted key prefix of the mapping, e.g. ``"stages.match"``.
    lines : ``{dotted_key: line}`` from :func:`workflow.io.yaml_io.load_yaml`.
    """
    lines = lines or {}
    line_of = lambda k: lines.get(k, base_line)  # noqa: E731
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"must be a mapping of parameters (got {data!r})", path=path,
                          line=line_of(key), key=key, fix="write 'name: value' pairs")
    known = {f.name: f for f in yaml_fields(cls)}
    hints = _resolve_types(cls)
    values = {}
    for name, value in data.items():
        dotted = f"{key}.{name}" if key else str(name)
        if name not in known:
            raise ConfigError(f"unknown parameter (got {name!r})", path=path, line=line_of(dotted),
                              key=dotted, fix=did_you_mean(name, sorted(known)))
        values[name] = coerce_value(value, hints[name], known[name].metadata,
                                    where=dict(path=path, line=line_of(dotted), key=dotted))
    try:
        obj = cls(**values)
    except TypeError as exc:  # a required field without default
        raise ConfigError(str(exc), path=path, line=line_of(key), key=key,
                          fix="add the missing key") from None
    check = getattr(obj, "check", None)
    if check is not None:
        problem = check()
        if problem:
            k, msg, fix = problem
            dotted = f"{key}.{k}" if key else k
            raise ConfigError(msg, path=path, line=line_of(dotted), key=dotted, fix=fix)
    return obj


def params_to_dict(obj) -> dict:
    """Plain JSON-able dict of a params dataclass's YAML keys (tuples become lists)."""
    def conv(v):
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        if dataclasses.is_dataclass(v):
            return params_to_dict(v)
        return v
    return {f.name: conv(getattr(obj, f.name)) for f in yaml_fields(obj)}


def describe_params(cls) -> list[dict]:
    """Rows (name, type, default, range, help) for the reference docs."""
    rows = []
    hints = _resolve_types(cls)
    for f in yaml_fields(cls):
        m = f.metadata
        rng = ""
        if m.get("choices"):
            rng = " / ".join(map(str, m["choices"]))
        elif m.get("min") is not None or m.get("max") is not None:
            lo = m.get("min") if m.get("min") is not None else "-inf"
            hi = m.get("max") if m.get("max") is not None else "inf"
            rng = f"[{lo}, {hi}]" + (" odd" if m.get("odd") else "")
        default = f.default if f.default is not MISSING else "(required)"
        rows.append(dict(name=f.name, type=_type_name(hints[f.name]), default=default, range=rng,
                         help=m.get("help", "")))
    return rows


@dataclass(frozen=True)
class NoParams:
    """For stages without parameters."""
