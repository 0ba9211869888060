"""Reading one stage's section of `params.yaml` into that stage's params dataclass."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, TypeVar

import yaml

from pipeline.core.errors import InputError

P = TypeVar("P")

DEFAULT_PARAMS = Path("params.yaml")


def read_yaml(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise InputError(path, "params file not found")
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise InputError(path, f"not valid YAML ({err.__class__.__name__})") from err
    if not isinstance(data, dict):
        raise InputError(path, "expected a mapping of stage sections at the top level")
    return data


def from_mapping(cls: type[P], values: dict[str, Any], where: str) -> P:
    """Build dataclass `cls` from `values`; unknown keys are an error, missing keys use defaults."""
    fields = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(values) - fields)
    if unknown:
        raise InputError(where, f"unknown parameter(s) {', '.join(unknown)}")
    return cls(**values)


def load_section(cls: type[P], section: str, path: Path = DEFAULT_PARAMS) -> P:
    """The `section` of the params file as a `cls`; a missing file or section gives the defaults."""
    if not path.exists():
        return cls()
    data = read_yaml(path)
    values = data.get(section) or {}
    if not isinstance(values, dict):
        raise InputError(path, f"section '{section}' must be a mapping")
    return from_mapping(cls, values, f"{path} [{section}]")
