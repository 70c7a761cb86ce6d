"""Export the record models as JSON Schema files for auditors and external tools."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from schemas.atomic import atomic_path
from schemas.audit import Violation
from schemas.augment import AugmentVariant
from schemas.dataset import FrameLocation
from schemas.pointmaps import PointMapIndex
from schemas.records import RECORD_MODELS, ExcludedRecording, Record
from schemas.split import SplitAssignment, SplitDecision

# Every record a stage writes: the core contracts plus the later stages' own tables.
EXPORTED_MODELS: tuple[type[Record], ...] = (
    *RECORD_MODELS,
    SplitAssignment,
    SplitDecision,
    AugmentVariant,
    PointMapIndex,
    FrameLocation,
    ExcludedRecording,
    Violation,
)

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"


def json_schema(model: type[Record]) -> dict[str, Any]:
    """The JSON Schema of one record model, carrying its schema name and version."""
    schema = model.model_json_schema()
    schema["$schema"] = JSON_SCHEMA_DIALECT
    schema["$id"] = schema_file_name(model)
    schema["schema_name"] = model.SCHEMA_NAME
    schema["schema_version"] = model.SCHEMA_VERSION
    return schema


def schema_file_name(model: type[Record]) -> str:
    return f"{model.SCHEMA_NAME}.schema.json"


def export_json_schemas(out_dir: str | Path) -> list[Path]:
    """Write ``<SchemaName>.schema.json`` per model and ``index.json``; returns the paths written."""
    out_dir = Path(out_dir)
    models = sorted(EXPORTED_MODELS, key=lambda model: model.SCHEMA_NAME)
    documents = {schema_file_name(model): json_schema(model) for model in models}
    documents["index.json"] = {
        "schemas": [
            {"name": model.SCHEMA_NAME, "version": model.SCHEMA_VERSION, "file": schema_file_name(model)}
            for model in models
        ]
    }
    written = []
    for name, document in documents.items():
        with atomic_path(out_dir / name) as tmp:
            tmp.write_text(json.dumps(document, indent=2, sort_keys=True, ensure_ascii=False) + "\n")
        written.append(out_dir / name)
    return written
