"""Reading weights files (safetensors, and foreign torch pickles without running them) and
the JSON configs beside them, with one-line errors.

A truncated, garbled or foreign file is bad input: `InputError(<the file>, <problem>)`,
never a traceback from the safetensors, pickle or JSON parser.
"""

from __future__ import annotations

import pickle
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file

from pipeline.core.errors import InputError, first_line
from pipeline.core.text import read_json


def read_json_object(path: Path | str) -> dict[str, Any]:
    """The JSON object in the file at `path`; not JSON or not an object is an `InputError`."""
    path = Path(path)
    data = read_json(path)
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


# Globals a torch pickle may name beyond what `torch.load(weights_only=True)` already takes
# (tensors, storages, dtypes, OrderedDict, builtin containers and scalars): none.
ALLOWED_GLOBALS: tuple[Any, ...] = ()


def load_torch_pickle(path: Path | str) -> Any:
    """The content of a `torch.save` file, read with `weights_only=True` and the allow-list
    above: a pickle that names any other global (a class, `os.system`...) is refused with an
    `InputError` naming it, before anything in it runs."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "checkpoint not found")
    try:
        with torch.serialization.safe_globals(list(ALLOWED_GLOBALS)):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        named = re.search(r"GLOBAL ([\w.]+)", str(err))
        what = f"the global {named.group(1)}" if named else "an object outside the allow-list"
        raise InputError(path, f"refused: the pickle names {what} (weights-only load)") from err
    except (RuntimeError, OSError, EOFError, ValueError) as err:
        raise InputError(path, f"not a readable torch checkpoint ({first_line(err)})") from err


def check_state_keys(
    path: Path | str, state: Mapping[str, torch.Tensor], expected: Mapping[str, torch.Tensor]
) -> None:
    """A one-line `InputError` naming the file unless `state` has exactly the keys and
    shapes of `expected` (counts and the first few missing, unexpected and misshapen keys),
    and a floating-point tensor of finite values wherever `expected` has one."""
    missing = [k for k in expected if k not in state]
    unexpected = [k for k in state if k not in expected]
    shapes = [
        f"{k} {list(state[k].shape)} != {list(v.shape)}"
        for k, v in expected.items()
        if k in state and state[k].shape != v.shape
    ]
    problems = [
        f"{len(items)} {what} ({', '.join(items[:3])}{', ...' if len(items) > 3 else ''})"
        for items, what in ((missing, "missing"), (unexpected, "unexpected"), (shapes, "misshapen"))
        if items
    ]
    if problems:
        raise InputError(path, "keys do not map one to one: " + "; ".join(problems))
    for key, value in expected.items():
        if value.is_floating_point() and (problem := _float_problem(state[key])):
            raise InputError(path, f"tensor {key} {problem}")


def _float_problem(tensor: torch.Tensor) -> str:
    """What is wrong with a tensor loaded into a floating-point weight ("" if nothing): an
    integer one would be cast without a word, a NaN or inf would poison every output."""
    if not tensor.is_floating_point():
        return f"is {str(tensor.dtype).removeprefix('torch.')}, not floating point"
    bad = int((~torch.isfinite(tensor)).sum())
    return f"holds {bad} non-finite values (NaN or inf)" if bad else ""
