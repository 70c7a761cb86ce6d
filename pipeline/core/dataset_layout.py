"""The assembled dataset directory (data/endocausal) as provenance and audit read it.

A dataset directory plus the raw directory is all they need: the tables of
``schemas.dataset.DATASET_TABLES``, ``meta/info.json`` (counts, code version, params hash) and
``meta/params.json`` (the parameters the dataset was built with).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from pipeline.config import Params

INFO = "meta/info.json"
PARAMS = "meta/params.json"


class DatasetDirError(ValueError):
    """The directory is not an assembled dataset: its info or parameters are missing or unreadable."""


@dataclass(frozen=True)
class DatasetDir:
    """An assembled dataset and the raw recordings it was built from."""

    root: Path
    raw: Path
    info: Mapping[str, Any]
    params: Params  # as built, from meta/params.json

    def table(self, name: str) -> Path:
        return self.root / "tables" / f"{name}.parquet"


def open_dataset(root: str | Path, raw: str | Path) -> DatasetDir:
    """Read ``root``'s info and parameters; errors name the file."""
    root = Path(root)
    documents = []
    for name in (INFO, PARAMS):
        path = root / name
        try:
            documents.append(json.loads(path.read_text()))
        except (OSError, json.JSONDecodeError) as exc:
            raise DatasetDirError(f"{path}: not an assembled dataset ({exc})") from exc
    info, params = documents
    try:
        return DatasetDir(root, Path(raw), info, Params.model_validate(params))
    except ValidationError as exc:
        raise DatasetDirError(f"{root / PARAMS}: invalid parameters: {exc}") from exc
