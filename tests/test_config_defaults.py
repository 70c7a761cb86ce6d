"""params.yaml is the one source of every value: each code default of the Params models equals it."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, TypeAdapter

from pipeline.config import Params

PARAMS_YAML = Path(__file__).resolve().parents[1] / "params.yaml"


def _diff(code: Any, given: Any, key: str) -> list[str]:
    """Dotted keys where the JSON value ``code`` differs from the raw YAML value ``given``."""
    if not (isinstance(code, dict) and isinstance(given, dict)):
        return [] if code == given else [f"{key}: code {code!r} != params.yaml {given!r}"]
    problems = [f"{key}.{name}: not in params.yaml" for name in code.keys() - given.keys()]
    problems += [f"{key}.{name}: not in the code" for name in given.keys() - code.keys()]
    for name in code.keys() & given.keys():
        problems += _diff(code[name], given[name], f"{key}.{name}")
    return sorted(problems)


def default_mismatches(model: type[BaseModel], raw: dict[str, Any], prefix: str = "") -> list[str]:
    """Every field of ``model`` whose code default (as JSON) is not ``raw``'s value, by dotted key;
    required fields that are models are walked in turn."""
    problems: list[str] = []
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        if name not in raw:
            problems.append(f"{key}: not in params.yaml")
        elif not field.is_required():
            default = field.get_default(call_default_factory=True)
            problems += _diff(TypeAdapter(field.annotation).dump_python(default, mode="json"), raw[name], key)
        elif isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel):
            problems += default_mismatches(field.annotation, raw[name], f"{key}.")
    return problems


def test_code_defaults_equal_params_yaml() -> None:
    raw = yaml.safe_load(PARAMS_YAML.read_text())
    assert default_mismatches(Params, raw) == []
    altered = {**raw, "runtime": {k: v for k, v in raw["runtime"].items() if k != "history"}}
    altered["train"] = {**raw["train"], "lora": {**raw["train"]["lora"], "rank": 8}}
    assert default_mismatches(Params, altered) == [
        "train.lora.rank: code 16 != params.yaml 8",
        "runtime.history: not in params.yaml",
    ]
