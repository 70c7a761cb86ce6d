"""Arrow schemas derived from the pydantic records, so tables can never drift from the models."""

from __future__ import annotations

import types
from datetime import datetime
from enum import StrEnum
from typing import Annotated, Any, Union, get_args, get_origin

import pyarrow as pa
from pydantic import BaseModel

from schemas.records import Record

_SCALARS: dict[type, pa.DataType] = {
    bool: pa.bool_(),
    int: pa.int64(),
    float: pa.float64(),
    str: pa.string(),
    datetime: pa.timestamp("us", tz="UTC"),
}


def arrow_schema(model: type[Record]) -> pa.Schema:
    """The Arrow schema of ``model``: one column per field, nullable only where Optional.

    str/StrEnum -> string, int -> int64, float -> float64, bool -> bool, datetime ->
    timestamp[us, UTC], list[T] -> list<T>, nested model -> struct. The metadata holds the
    model's ``SCHEMA_NAME`` and ``SCHEMA_VERSION``.
    """
    return pa.schema(
        _fields(model),
        metadata={"schema_name": model.SCHEMA_NAME, "schema_version": model.SCHEMA_VERSION},
    )


def _fields(model: type[BaseModel]) -> list[pa.Field]:
    fields = []
    for name, info in model.model_fields.items():
        arrow_type, nullable = _arrow_type(info.annotation, f"{model.__name__}.{name}")
        fields.append(pa.field(name, arrow_type, nullable=nullable))
    return fields


def _arrow_type(annotation: Any, where: str) -> tuple[pa.DataType, bool]:
    """(Arrow type, nullable) of one annotation."""
    origin = get_origin(annotation)
    if origin is Annotated:
        return _arrow_type(get_args(annotation)[0], where)
    if origin in (Union, types.UnionType):
        members = [arg for arg in get_args(annotation) if arg is not type(None)]
        if len(members) != 1:
            raise TypeError(f"{where}: only 'X | None' unions map to Arrow, got {annotation}")
        return _arrow_type(members[0], where)[0], True
    if origin is list:
        item_type, item_nullable = _arrow_type(get_args(annotation)[0], where)
        return pa.list_(pa.field("item", item_type, nullable=item_nullable)), False
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return pa.struct(_fields(annotation)), False
    if isinstance(annotation, type) and issubclass(annotation, StrEnum):
        return pa.string(), False
    if annotation in _SCALARS:
        return _SCALARS[annotation], False
    raise TypeError(f"{where}: no Arrow type for annotation {annotation!r}")
