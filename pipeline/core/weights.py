"""Reading weights files (safetensors) and the JSON configs beside them, with one-line errors.

A truncated, garbled or foreign file is bad input: `InputError(<the file>, <problem>)`,
never a traceback from the safetensors or JSON parser.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from pipeline.core.errors import InputError, first_line


def read_json_object(path: Path | str) -> dict[str, Any]:
    """The JSON object in the file at `path`; not JSON or not an object is an `InputError`."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (ValueError, UnicodeDecodeError) as err:  # JSONDecodeError is a ValueError
        raise InputError(path, f"not valid JSON ({first_line(err)})") from err
    if not isinstance(data, dict):
        raise InputError(path, f"expected a JSON object, found {type(data).__name__}")
    return data


def check_weights(path: Path | str) -> None:
    """An `InputError` naming the safetensors file at `path` unless its header is whole and
    covers the file (reads the header only: a truncated file fails here)."""
    path = Path(path)
    try:
        with safe_open(str(path), framework="pt"):
            pass
    except SafetensorError as err:
        raise InputError(path, f"not a readable safetensors file ({first_line(err)})") from err


def load_weights(path: Path | str, device: torch.device | str = "cpu") -> dict[str, torch.Tensor]:
    """The tensors of the safetensors file at `path`; a truncated or garbled file (or no file)
    is an `InputError` naming it."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "weights file not found")
    try:
        return load_file(str(path), device=str(device))
    except SafetensorError as err:
        raise InputError(path, f"not a readable safetensors file ({first_line(err)})") from err
