"""Parquet tables of records: validated on write and on read, deterministic bytes.

Rows are validated with pydantic in batches, sorted by the model's ``SORT_KEY`` (enum
columns in vocabulary order) and written atomically with zstd compression and no index,
so the same rows always give the same file. Row numbers in errors are 0-based: positions
in the input when writing, in the file when reading.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Iterable, Iterator, Mapping
from enum import StrEnum
from pathlib import Path
from typing import Any, TypeVar

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from pydantic import TypeAdapter, ValidationError

from schemas.arrow import arrow_schema
from schemas.atomic import atomic_path
from schemas.errors import EndoCausalError
from schemas.records import Record

R = TypeVar("R", bound=Record)

_BATCH_ROWS = 65_536
_MAX_PROBLEMS = 5
_KEY_LABELS = {"recording_id": "recording", "episode_id": "episode", "step": "step", "frame_index": "frame"}


class SchemaValidationError(EndoCausalError, ValueError):
    """A table's schema or one of its rows breaks its record model."""


def write_table(rows: Iterable[R] | Iterable[Mapping[str, Any]], model: type[R], path: str | Path) -> Path:
    """Validate ``rows`` as ``model``, sort them by ``model.SORT_KEY`` and write Parquet atomically."""
    path = Path(path)
    schema = arrow_schema(model)
    adapter = _list_adapter(model)
    batches = [
        pa.RecordBatch.from_pylist(adapter.dump_python(_validate(chunk, model, path, offset)), schema=schema)
        for offset, chunk in _chunks(rows)
    ]
    table = _sorted(pa.Table.from_batches(batches, schema=schema), model)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", row_group_size=_BATCH_ROWS)
    return path


def write_table_by_group(groups: Iterable[Iterable[R]], model: type[R], path: str | Path) -> Path:
    """Write a table one group at a time (e.g. one episode per group), never holding it whole.

    Each group is validated and sorted like ``write_table``; the groups must come in
    increasing order of the first ``SORT_KEY`` column, with each value in one group only,
    so the file is sorted as a whole. The file appears atomically when all groups are in.
    """
    path = Path(path)
    schema = arrow_schema(model)
    adapter = _list_adapter(model)
    head = model.SORT_KEY[0]
    previous = None
    with atomic_path(path) as tmp, pq.ParquetWriter(tmp, schema, compression="zstd") as writer:
        offset = 0
        for group in groups:
            rows = list(group)
            if not rows:
                continue
            records = _validate(rows, model, path, offset)
            offset += len(records)
            table = _sorted(pa.Table.from_pylist(adapter.dump_python(records), schema=schema), model)
            first, last = table.column(head)[0].as_py(), table.column(head)[-1].as_py()
            if previous is not None and first <= previous:
                raise ValueError(f"{path}: groups out of order: {head} {first!r} after {previous!r}")
            previous = last
            writer.write_table(table, row_group_size=_BATCH_ROWS)
    return path


def read_table(path: str | Path, model: type[Record], where: Mapping[str, Any] | None = None) -> pa.Table:
    """Read a Parquet table after checking its schema and every row against ``model``.

    ``where`` keeps only rows whose columns equal the given values (e.g. one recording);
    row groups that cannot match are skipped, so one episode is read without the rest.
    Row numbers in errors then count the kept rows.
    """
    table, _ = _load(Path(path), model, keep_records=False, where=where)
    return table


def read_records(path: str | Path, model: type[R], where: Mapping[str, Any] | None = None) -> list[R]:
    """Read a Parquet table as validated ``model`` instances, in file order (``where`` as read_table)."""
    _, records = _load(Path(path), model, keep_records=True, where=where)
    return records


def _load(path: Path, model: type[R], keep_records: bool, where: Mapping[str, Any] | None) -> tuple[pa.Table, list[R]]:
    filters = [(column, "==", value) for column, value in where.items()] if where else None
    try:
        table = pq.read_table(path, filters=filters)
    except (OSError, pa.ArrowException) as exc:
        raise SchemaValidationError(f"{path}: cannot read Parquet table: {exc}") from exc
    _check_schema(path, table.schema, model)
    records: list[R] = []
    offset = 0
    for batch in table.to_batches(max_chunksize=_BATCH_ROWS):
        validated = _validate(batch.to_pylist(), model, path, offset)
        if keep_records:
            records.extend(validated)
        offset += batch.num_rows
    return table, records


def _check_schema(path: Path, found: pa.Schema, model: type[Record]) -> None:
    """Raise naming every missing, extra or mistyped column (nullability is left to row checks)."""
    expected = arrow_schema(model)
    problems = []
    metadata = found.metadata or {}
    for key in (b"schema_name", b"schema_version"):
        want = expected.metadata[key]
        if key in metadata and metadata[key] != want:
            problems.append(f"{key.decode()} is '{metadata[key].decode()}', expected '{want.decode()}'")
    for field in expected:
        if field.name not in found.names:
            problems.append(f"missing column '{field.name}' ({field.type})")
        elif _canonical(found.field(field.name).type) != _canonical(field.type):
            problems.append(f"column '{field.name}' has type {found.field(field.name).type}, expected {field.type}")
    problems += [f"extra column '{name}'" for name in found.names if name not in expected.names]
    if problems:
        contract = f"{model.SCHEMA_NAME} {model.SCHEMA_VERSION}"
        raise SchemaValidationError(f"{path}: schema does not match {contract}: " + "; ".join(problems))


def _canonical(arrow_type: pa.DataType) -> pa.DataType:
    """The type with nullability and list item names dropped, for comparison."""
    if pa.types.is_list(arrow_type) or pa.types.is_large_list(arrow_type):
        return pa.list_(_canonical(arrow_type.value_type))
    if pa.types.is_struct(arrow_type):
        return pa.struct([pa.field(f.name, _canonical(f.type)) for f in arrow_type])
    return arrow_type


def _validate(rows: list[Any], model: type[R], path: Path, offset: int) -> list[R]:
    try:
        return _list_adapter(model).validate_python(rows)
    except ValidationError as exc:
        errors = exc.errors(include_url=False)
        lines = [_describe(path, rows, offset, error) for error in errors[:_MAX_PROBLEMS]]
        if len(errors) > _MAX_PROBLEMS:
            lines.append(f"{path}: ... and {len(errors) - _MAX_PROBLEMS} more problems")
        raise SchemaValidationError("\n".join(lines)) from None


def _describe(path: Path, rows: list[Any], offset: int, error: Mapping[str, Any]) -> str:
    """``file: row N (recording r, frame f): field 'x': problem (got value)``."""
    index, *field = error["loc"]
    row = rows[index]
    values = row if isinstance(row, Mapping) else getattr(row, "__dict__", {})
    key = ", ".join(f"{label} {values[name]}" for name, label in _KEY_LABELS.items() if name in values)
    where = f"row {offset + index}" + (f" ({key})" if key else "")
    if not field:
        return f"{path}: {where}: {error['msg']}"
    got = repr(error["input"])
    got = got if len(got) <= 80 else got[:77] + "..."
    return f"{path}: {where}: field '{'.'.join(map(str, field))}': {error['msg']} (got {got})"


def _chunks(rows: Iterable[Any]) -> Iterator[tuple[int, list[Any]]]:
    iterator = iter(rows)
    offset = 0
    while chunk := list(itertools.islice(iterator, _BATCH_ROWS)):
        yield offset, chunk
        offset += len(chunk)


def _sorted(table: pa.Table, model: type[Record]) -> pa.Table:
    """Stable sort by ``SORT_KEY``; enum columns sort in vocabulary order, not alphabetically."""
    if not model.SORT_KEY or table.num_rows == 0:
        return table
    columns = []
    for name in model.SORT_KEY:
        annotation = model.model_fields[name].annotation
        column = table[name]
        if isinstance(annotation, type) and issubclass(annotation, StrEnum):
            column = pc.index_in(column, value_set=pa.array([member.value for member in annotation]))
        columns.append(column)
    keys = pa.table(columns, names=[f"k{i}" for i in range(len(columns))])
    order = pc.sort_indices(keys, sort_keys=[(f"k{i}", "ascending") for i in range(len(columns))])
    return table.take(order)


@functools.cache
def _list_adapter(model: type[R]) -> TypeAdapter[list[R]]:
    return TypeAdapter(list[model])  # type: ignore[valid-type]
