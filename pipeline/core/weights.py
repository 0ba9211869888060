"""Reading weights files (safetensors, and foreign torch pickles without running them) and
the JSON configs beside them, with one-line errors.

A truncated, garbled or foreign file is bad input: `InputError(<the file>, <problem>)`,
never a traceback from the safetensors, pickle or JSON parser.
"""

from __future__ import annotations

import pickle
import types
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


class Inert:
    """What a pickled global outside torch's weights-only allow-list (tensors, storages,
    dtypes, OrderedDict, builtin scalars and containers) becomes: a Lightning checkpoint
    pickles its scheduler, optimizer and their bound methods, and an unsafe file its
    `os.system`. Each is replaced by this class, which takes any arguments, state and items
    and keeps none of them, so no code of the file runs; only tensors come back real."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        pass

    def __call__(self, *args: Any, **kwargs: Any) -> Inert:
        return Inert()

    def __setstate__(self, state: Any) -> None:
        pass

    def __setitem__(self, key: Any, value: Any) -> None:
        pass

    def append(self, item: Any) -> None:
        pass

    def extend(self, items: Any) -> None:
        pass


class InertUnpickler(pickle.Unpickler):
    """The standard unpickler with one gate: every global the pickle names is looked up in
    torch's own weights-only allow-list, and anything else is `Inert`. The standard
    unpickler calls and builds only what this returns, so nothing outside that list runs."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        from torch._weights_only_unpickler import _get_allowed_globals

        super().__init__(*args, **kwargs)
        self.allowed = _get_allowed_globals()  # built once per file, not per global

    def find_class(self, module: str, name: str) -> Any:
        return self.allowed.get(f"{module}.{name}", Inert)


def _inert_load(stream: Any, **kwargs: Any) -> Any:
    return InertUnpickler(stream, **kwargs).load()


# A pickle module for `torch.load(pickle_module=...)`: torch reads storages itself and
# unpickles the rest with this module's `Unpickler` (and `load`, for the legacy format).
INERT_PICKLE = types.SimpleNamespace(Unpickler=InertUnpickler, load=_inert_load, __name__="inert")


def load_torch_pickle(path: Path | str) -> Any:
    """The content of a `torch.save` file with every global it names outside torch's
    weights-only allow-list standing for an `Inert` placeholder (`InertUnpickler`): nothing
    in the file runs, and what is not a tensor, a number, a string or a container of them
    comes back inert (a Lightning checkpoint's scheduler and optimizer objects, a payload)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "checkpoint not found")
    try:
        return torch.load(path, map_location="cpu", weights_only=False, pickle_module=INERT_PICKLE)
    except (pickle.UnpicklingError, RuntimeError, OSError, EOFError, ValueError) as err:
        raise InputError(path, f"not a readable torch checkpoint ({first_line(err)})") from err


def check_state_keys(
    path: Path | str, state: Mapping[str, torch.Tensor], expected: Mapping[str, torch.Tensor]
) -> None:
    """A one-line `InputError` naming the file unless `state` has exactly the keys and
    shapes of `expected` (counts and the first few missing, unexpected and misshapen keys),
    and a floating-point tensor of finite values wherever `expected` has one."""
    if not isinstance(state, Mapping):
        raise InputError(path, f"its state dict is a {type(state).__name__}, not a mapping")
    foreign = [str(k) for k, v in state.items() if not isinstance(v, torch.Tensor)]
    if foreign:
        raise InputError(path, f"{len(foreign)} state dict entries are not tensors ({foreign[0]})")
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
