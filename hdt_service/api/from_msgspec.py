"""Pydantic models generated from the twin's msgspec Structs: one source of truth for the wire format.

The bus messages (:mod:`hdt_service.twin.schema`) are declared once, as msgspec Structs. The API
needs pydantic models of them (OpenAPI, request validation); :func:`model_of` builds each one from
the Struct's own type information (``msgspec.inspect``): field names, types, bounds, patterns,
lengths, closed enums, optional fields and defaults, the ``schema`` tag (a discriminator in unions),
descriptions. Nothing is copied by hand, so a field added to a Struct appears in the API at once.

Usage::

    from hdt_service.api.from_msgspec import field_type, model_of
    from hdt_service.twin import schema as s

    SafetyModel = model_of(s.SafetyState)        # a pydantic model named SafetyState
    Vec3 = field_type(s.Waypoint, "position")    # the annotation of one field, for API models of their own

Checks a type cannot carry (a unit quaternion's norm, lengths that must agree) stay in msgspec's
``__post_init__``; the API only ever sends messages msgspec built or decoded.
"""

from __future__ import annotations

import functools
from typing import Annotated, Any, Literal, Union

import msgspec
import msgspec.inspect as mi
from pydantic import BaseModel, ConfigDict, Field, create_model

TAG_FIELD = "schema_"
"""Python name of the ``schema`` tag field (``schema`` itself would shadow a BaseModel attribute)."""

CONFIG = ConfigDict(extra="forbid", regex_engine="python-re", allow_inf_nan=False, populate_by_name=True,
                    frozen=True)  # fmt: skip
"""As msgspec decodes: unknown fields refused, no NaN / infinity; Python's regex (the patterns use a look-ahead)."""


def _constraints(t: mi.Type) -> dict[str, Any]:
    names = ("gt", "ge", "lt", "le", "multiple_of", "min_length", "max_length", "pattern")
    return {n: v for n in names if (v := getattr(t, n, None)) is not None}


def _annotation(t: mi.Type) -> Any:
    """The pydantic annotation of one msgspec type (recursively)."""
    if isinstance(t, mi.Metadata):
        inner = _annotation(t.type)
        desc = (t.extra_json_schema or {}).get("description")
        return Annotated[inner, Field(description=desc)] if desc else inner
    scalar = {mi.IntType: int, mi.FloatType: float, mi.StrType: str, mi.BoolType: bool}
    if type(t) in scalar:
        c = _constraints(t)
        return Annotated[scalar[type(t)], Field(**c)] if c else scalar[type(t)]
    if isinstance(t, mi.NoneType):
        return type(None)
    if isinstance(t, mi.LiteralType):
        return Literal[t.values]
    if isinstance(t, mi.UnionType):
        members = tuple(_annotation(m) for m in t.types)
        union = Union[members]  # noqa: UP007 (built at run time from a tuple)
        tagged = [m for m in t.types if isinstance(m, mi.StructType) and m.tag is not None]
        if len(tagged) > 1 and len(tagged) == len(t.types):
            return Annotated[union, Field(discriminator=TAG_FIELD)]
        return union
    if isinstance(t, mi.TupleType):
        return tuple[tuple(_annotation(i) for i in t.item_types)] if t.item_types else tuple[()]
    if isinstance(t, mi.VarTupleType | mi.ListType):
        seq = tuple[_annotation(t.item_type), ...] if isinstance(t, mi.VarTupleType) else list[_annotation(t.item_type)]
        c = _constraints(t)
        return Annotated[seq, Field(**c)] if c else seq
    if isinstance(t, mi.DictType):
        d = dict[_annotation(t.key_type), _annotation(t.value_type)]
        c = _constraints(t)
        return Annotated[d, Field(**c)] if c else d
    if isinstance(t, mi.StructType):
        return model_of(t.cls)
    raise TypeError(f"no pydantic equivalent for msgspec type {t!r}")


def _default(f: mi.Field) -> Any:
    if f.required:
        return ...
    if f.default_factory is not msgspec.NODEFAULT:
        return Field(default_factory=f.default_factory)
    return f.default


@functools.cache
def model_of(struct: type[msgspec.Struct]) -> type[BaseModel]:
    """The pydantic model of a msgspec Struct (cached: one class per Struct), named as the Struct."""
    info = mi.type_info(struct)
    assert isinstance(info, mi.StructType)
    fields: dict[str, Any] = {}
    if info.tag is not None:
        fields[TAG_FIELD] = (Literal[info.tag], Field(alias=info.tag_field))  # required, as on the wire
    for f in info.fields:
        fields[f.name] = (_annotation(f.type), _default(f))
    doc = (struct.__doc__ or "").strip()
    return create_model(struct.__name__, __config__=CONFIG, __doc__=doc, __module__=__name__, **fields)


def field_type(struct: type[msgspec.Struct], name: str) -> Any:
    """The generated annotation of one field of ``struct`` (with its bounds), for the API's own models."""
    info = mi.type_info(struct)
    assert isinstance(info, mi.StructType)
    for f in info.fields:
        if f.name == name:
            return _annotation(f.type)
    raise KeyError(f"{struct.__name__} has no field {name!r}")


def literal_values(struct: type[msgspec.Struct], name: str) -> tuple[Any, ...]:
    """The closed set of values of a Literal field of ``struct`` (e.g. ``Task.status``)."""
    info = mi.type_info(struct)
    assert isinstance(info, mi.StructType)
    t = next(f.type for f in info.fields if f.name == name)
    t = t.type if isinstance(t, mi.Metadata) else t
    if not isinstance(t, mi.LiteralType):
        raise TypeError(f"{struct.__name__}.{name} is not a Literal")
    return t.values
