"""What a message's fields must be, read from the pydantic models (pure).

`spec_of_model` walks a model's ``model_fields``: each annotation (``Annotated``, unions,
``Literal``, tuples, lists, nested models, ndarray fields) and its constraints (``Ge``/``Gt``/
``Le``/``Lt``, lengths, patterns, the ``x-ndarray`` JSON schema of array fields) become a
`Spec` tree, from which `deploy.fuzz.strategies` builds valid values and their bad variants.
Nothing here is specific to one message: a new contract is fuzzed as soon as it is declared.
"""

from __future__ import annotations

import functools
import types
import typing
from dataclasses import dataclass, field
from typing import Any, Literal, SupportsFloat

import annotated_types as at
import numpy as np
from pydantic import BaseModel, WithJsonSchema
from pydantic.fields import FieldInfo

SpecKind = Literal[
    "number", "integer", "bool", "text", "bytes", "literal", "array", "tuple", "list",
    "model", "optional", "union", "any",
]


@dataclass(frozen=True, eq=False)  # compared and hashed by identity: specs are cached
class Spec:
    """One value's contract. Bounds are inclusive unless ``lo_open`` / ``hi_open``."""

    kind: SpecKind
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    allow_inf_nan: bool = True
    min_len: int | None = None
    max_len: int | None = None
    pattern: str | None = None
    choices: tuple[Any, ...] = ()
    items: tuple[Spec, ...] = ()  # tuple elements, the list item, union options, optional inner
    array: dict[str, Any] | None = None  # the x-ndarray schema
    model: type[BaseModel] | None = None
    fields: dict[str, Field_] = field(default_factory=dict)


@dataclass(frozen=True, eq=False)
class Field_:
    """A model field: its spec and whether the body must carry it."""

    spec: Spec
    required: bool


def _flat(metadata: list[Any]) -> list[Any]:
    """Metadata with nested ``FieldInfo`` (``Field(...)`` inside ``Annotated``) unpacked."""
    out: list[Any] = []
    for item in metadata:
        out += _flat(list(item.metadata)) if isinstance(item, FieldInfo) else [item]
    return out


def _bound(value: object) -> float:
    """A ``Ge``/``Gt``/``Le``/``Lt`` bound as a float (annotated-types admits any comparable)."""
    if not isinstance(value, SupportsFloat):
        raise TypeError(f"bound {value!r} is not a number: the fuzzer's bounds are numeric")
    return float(value)


def _constraints(metadata: list[Any]) -> dict[str, Any]:
    """Bounds and lengths from annotated-types / pydantic metadata, intersected when repeated
    (``Count`` with ``Field(ge=1, le=1024)`` on top keeps the tighter of each)."""
    out: dict[str, Any] = {}

    def lower(value: float, open_: bool) -> None:
        if "lo" not in out or value > out["lo"] or (value == out["lo"] and open_):
            out["lo"], out["lo_open"] = value, open_

    def upper(value: float, open_: bool) -> None:
        if "hi" not in out or value < out["hi"] or (value == out["hi"] and open_):
            out["hi"], out["hi_open"] = value, open_

    for item in _flat(metadata):
        if isinstance(item, at.Ge):
            lower(_bound(item.ge), False)
        elif isinstance(item, at.Gt):
            lower(_bound(item.gt), True)
        elif isinstance(item, at.Le):
            upper(_bound(item.le), False)
        elif isinstance(item, at.Lt):
            upper(_bound(item.lt), True)
        elif isinstance(item, at.MinLen):
            out["min_len"] = max(out.get("min_len", 0), item.min_length)
        elif isinstance(item, at.MaxLen):
            out["max_len"] = min(out.get("max_len", item.max_length), item.max_length)
        elif isinstance(item, WithJsonSchema) and item.json_schema:
            if "x-ndarray" in item.json_schema:
                out["array"] = dict(item.json_schema["x-ndarray"])
        else:
            pattern = getattr(item, "pattern", None)
            if isinstance(pattern, str):
                out["pattern"] = pattern
            if getattr(item, "allow_inf_nan", None) is False:
                out["allow_inf_nan"] = False
    return out


def spec_of(annotation: Any, metadata: list[Any] | None = None) -> Spec:
    """The `Spec` of a value annotated ``annotation`` with constraints ``metadata``."""
    metadata = list(metadata or [])
    origin = typing.get_origin(annotation)
    if origin is typing.Annotated:
        base, *extra = typing.get_args(annotation)
        return spec_of(base, [*extra, *metadata])
    c = _constraints(metadata)
    if "array" in c or annotation is np.ndarray:
        return Spec("array", array=c.get("array") or {"dtypes": None, "shape": None})
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(annotation)
        inner = tuple(spec_of(o) for o in options if o is not type(None))
        if len(inner) < len(options):
            return Spec("optional", items=(inner[0] if len(inner) == 1 else Spec("union",
                                                                              items=inner),))
        return Spec("union", items=inner)
    if origin is Literal:
        return Spec("literal", choices=typing.get_args(annotation))
    if origin is tuple:
        args = typing.get_args(annotation)
        if len(args) == 2 and args[1] is Ellipsis:
            return Spec("list", items=(spec_of(args[0]),), min_len=c.get("min_len"),
                        max_len=c.get("max_len"))
        return Spec("tuple", items=tuple(spec_of(a) for a in args))
    if origin is list:
        (item,) = typing.get_args(annotation) or (Any,)
        return Spec("list", items=(spec_of(item),), min_len=c.get("min_len"),
                    max_len=c.get("max_len"))
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return spec_of_model(annotation)
    bounds = {k: c[k] for k in ("lo", "hi", "lo_open", "hi_open") if k in c}
    if annotation is bool:
        return Spec("bool")
    if annotation is int:
        return Spec("integer", **bounds)
    if annotation is float:
        return Spec("number", allow_inf_nan=c.get("allow_inf_nan", True), **bounds)
    if annotation is str:
        return Spec("text", min_len=c.get("min_len"), max_len=c.get("max_len"),
                    pattern=c.get("pattern"))
    if annotation is bytes:
        return Spec("bytes", min_len=c.get("min_len"), max_len=c.get("max_len"))
    return Spec("any")


@functools.cache
def spec_of_model(model: type[BaseModel]) -> Spec:
    """A model's fields, each with its spec and whether it is required."""
    fields = {
        name: Field_(spec_of(info.annotation, list(info.metadata)), info.is_required())
        for name, info in model.model_fields.items()
    }
    return Spec("model", model=model, fields=fields)
