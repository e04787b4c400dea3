"""One-line protocol errors: `<file>: <field path>: <problem and what is allowed>`.

Pydantic reports where and what; a therapist also needs to know what would be accepted. The
allowed range is read from the same `Field` constraints that validate, so the message and
the rule cannot drift apart.
"""

from __future__ import annotations

import datetime
import types
import typing
from typing import Any, Literal

import annotated_types
from pydantic import BaseModel, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import ErrorDetails, PydanticCustomError

RULE_ERROR = "protocol_rule"

_TYPE_ERRORS = {
    "float_type",
    "float_parsing",
    "int_type",
    "int_parsing",
    "int_from_float",
    "string_type",
    "bool_type",
    "model_type",
    "model_attributes_type",
    "dict_type",
    "tuple_type",
    "list_type",
}
_RANGE_ERRORS = {"greater_than_equal", "less_than_equal", "greater_than", "less_than"}
_LENGTH_ERRORS = {"too_short", "too_long", "string_too_short", "string_too_long", "string_pattern_mismatch"}


class ProtocolError(ValueError):
    """A protocol that cannot be used, said in one line a therapist can act on."""

    def __init__(self, source: str, where: str | None, problem: str) -> None:
        self.source, self.where, self.problem = str(source), where, problem
        parts = [self.source, where, problem] if where else [self.source, problem]
        super().__init__(": ".join(parts).replace("\n", " "))

    @classmethod
    def from_validation_error(cls, source: str, error: ValidationError, model: type[BaseModel]) -> ProtocolError:
        """The first problem pydantic found, with a count of the others."""
        details = [d for d in error.errors() if not _is_echo(d)] or error.errors()
        where, problem = describe(details[0], model)
        if len(details) > 1:
            others = len(details) - 1
            problem += f" (and {others} more problem{'s' if others > 1 else ''})"
        return cls(source, where, problem)


def rule_violation(path: str, problem: str) -> PydanticCustomError:
    """A cross-field rule broken; `path` is relative to the model whose validator raises it."""
    return PydanticCustomError(RULE_ERROR, "{path}: {problem}", {"path": path, "problem": problem})


def field_path(loc: tuple[int | str, ...]) -> str:
    """('steps', 2, 'targets', 'pip_deg') -> 'steps[2].targets.pip_deg'."""
    path = ""
    for item in loc:
        path += f"[{item}]" if isinstance(item, int) else (f".{item}" if path else str(item))
    return path


def describe(detail: ErrorDetails, model: type[BaseModel]) -> tuple[str, str]:
    """(field path, problem) for one pydantic error detail against the root `model`."""
    loc, kind, value = tuple(detail["loc"]), detail["type"], detail.get("input")
    if kind == RULE_ERROR:
        ctx = detail["ctx"]
        return ".".join(p for p in (field_path(loc), ctx["path"]) if p), ctx["problem"]
    where = field_path(loc) or "protocol"
    if kind == "extra_forbidden":
        parent = _model_at(model, loc[:-1])
        fields = ", ".join(parent.model_fields) if parent else "none"
        return where, f"unknown field; allowed fields here: {fields}"
    allowed = _allowed_at(model, loc)
    suffix = f"; allowed: {allowed}" if allowed else ""
    if kind == "missing":
        return where, f"missing; required: {allowed}" if allowed else "missing; required"
    if kind == "literal_error":
        return where, f"unknown value {_shown(value)}{suffix}"
    if kind == "finite_number":
        return where, f"{_shown(value)} is not a finite number{suffix}"
    if kind in _RANGE_ERRORS:
        return where, f"{_shown(value)} is out of range{suffix}"
    if kind in _LENGTH_ERRORS:
        shown = f"has {_shown(value)}" if isinstance(value, list | tuple) else f"{_shown(value)} is not allowed"
        return where, f"{shown}{suffix}"
    if kind in _TYPE_ERRORS:
        return where, f"got {_kind(value)}{suffix}"
    return where, f"{detail['msg']}{suffix}"


def _is_echo(detail: ErrorDetails) -> bool:
    """Pydantic adds a 'too short' for a tuple whose items failed; the item errors say it all."""
    ctx = detail.get("ctx") or {}
    value = detail.get("input")
    return detail["type"] == "too_short" and isinstance(value, list | tuple) and ctx.get("actual_length") != len(value)


def _shown(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, str):
        return repr(value if len(value) <= 40 else value[:37] + "...")
    if isinstance(value, list | tuple):
        return f"{len(value)} item{'s' if len(value) != 1 else ''}"
    if isinstance(value, dict):
        return "a table"
    return repr(value)


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return f"a true/false value ({_shown(value)})"
    if isinstance(value, str):
        return f"text {_shown(value)}"
    if isinstance(value, float):
        return repr(value)  # 2.0, not 2: shows why a whole number was refused
    if isinstance(value, int):
        return f"the number {value}"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list | tuple):
        return "an array"
    if isinstance(value, datetime.date | datetime.time):
        return f"a date/time ({value.isoformat()})"
    return type(value).__name__


def _allowed_at(model: type[BaseModel], loc: tuple[int | str, ...]) -> str | None:
    """What the field (or the array item) at `loc` accepts, from its type and constraints."""
    if not loc:
        return f"a table of {', '.join(model.model_fields)}"
    if isinstance(loc[-1], int):
        item = _model_at(model, loc)
        return f"a table of {', '.join(item.model_fields)}" if item else None
    parent = _model_at(model, loc[:-1])
    field = parent.model_fields.get(loc[-1]) if parent else None
    if field is None:
        return None
    base, constraints = _unwrap(field.annotation, list(field.metadata))
    if typing.get_origin(base) is Literal:
        return ", ".join(str(v) for v in typing.get_args(base))
    if isinstance(base, type) and issubclass(base, BaseModel):
        return "a table of " + ", ".join(base.model_fields)
    low: float | None = None
    high: float | None = None
    pattern = None
    for c in constraints:
        if isinstance(c, annotated_types.Ge | annotated_types.Gt):
            low = _number(c.ge if isinstance(c, annotated_types.Ge) else c.gt)
        elif isinstance(c, annotated_types.Le | annotated_types.Lt):
            high = _number(c.le if isinstance(c, annotated_types.Le) else c.lt)
        elif isinstance(c, annotated_types.MinLen):
            low = c.min_length
        elif isinstance(c, annotated_types.MaxLen):
            high = c.max_length
        elif hasattr(c, "pattern") and c.pattern:
            pattern = c.pattern
    if typing.get_origin(base) is tuple:
        return f"{_span(low, high)} {loc[-1]}"
    if base is str:
        kind = "lowercase letters, digits and single hyphens," if pattern else "text"
        return f"{kind} {_span(low or None, high)} characters"
    unit = _unit(str(loc[-1]))
    noun = "a whole number" if base is int else "a number"
    return f"{noun} {_span(low, high, unit)}".rstrip()


def _number(bound: object) -> float | None:
    """A constraint's bound, if it is a number (every bound of a protocol's fields is)."""
    return bound if isinstance(bound, int | float) else None


def _span(low: float | None, high: float | None, unit: str = "") -> str:
    unit = f" {unit}" if unit else ""
    if low is not None and high is not None:
        return f"from {_bound(low)} to {_bound(high)}{unit}"
    if low is not None:
        return f"of at least {_bound(low)}{unit}"
    if high is not None:
        return f"of at most {_bound(high)}{unit}"
    return ""


def _bound(value: float) -> str:
    """A limit as a person writes it: whole numbers in full (1000000, not 1e+06)."""
    return str(value) if isinstance(value, int) else f"{value:g}"


def _unit(name: str) -> str:
    for suffix, unit in (("_deg_s", "deg/s"), ("_deg", "deg"), ("_s", "s")):
        if name.endswith(suffix):
            return unit
    return ""


def _unwrap(annotation: Any, constraints: list[Any]) -> tuple[Any, list[Any]]:
    """Strip Optional and Annotated, collecting the constraints found on the way."""
    while True:
        origin = typing.get_origin(annotation)
        if origin is typing.Annotated:
            annotation, *extra = typing.get_args(annotation)
            for item in extra:
                constraints.extend(item.metadata if isinstance(item, FieldInfo) else [item])
        elif origin in (typing.Union, types.UnionType):
            annotation = next(a for a in typing.get_args(annotation) if a is not type(None))
        else:
            return annotation, constraints


def _model_in(annotation: Any) -> type[BaseModel] | None:
    base, _ = _unwrap(annotation, [])
    if typing.get_origin(base) is tuple:
        base, _ = _unwrap(typing.get_args(base)[0], [])
    return base if isinstance(base, type) and issubclass(base, BaseModel) else None


def _model_at(model: type[BaseModel] | None, loc: tuple[int | str, ...]) -> type[BaseModel] | None:
    for item in loc:
        if isinstance(item, int):
            continue  # an index into a tuple of models: still the same model
        if model is None or item not in model.model_fields:
            return None
        model = _model_in(model.model_fields[item].annotation)
    return model
