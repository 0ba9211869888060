"""Finding, checking, identifying and saving Hugging Face checkpoints (a folder or a hub id)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch

from pipeline.core.errors import InputError
from pipeline.core.fingerprint import tree_sha256
from pipeline.core.ownership import folder_of
from pipeline.core.weights import read_json_object

MODEL_TYPE = "llava_onevision"


def quiet() -> None:
    """No per-shard progress bars from transformers inside the stages' own bars."""
    from transformers.utils import logging

    logging.disable_progress_bar()


# `save_pretrained`'s folder: configs, weights, tokenizer and chat template files.
MODEL_FOLDER = folder_of(
    "a saved VLM folder", ["*.json", "*.safetensors", "*.jinja", "*.txt", "*.model"], "config.json"
)


def save(model: Any, processor: Any, path: Path) -> None:
    """`save_pretrained` of both (safetensors weights, JSON configs, tokenizer, template)."""
    quiet()
    model.save_pretrained(path)
    processor.save_pretrained(path)


def is_local(model: str) -> bool:
    """A hub id is exactly `org/name`; anything that exists, or looks like a path, is local."""
    if Path(model).exists():
        return True
    parts = model.split("/")
    return model.startswith((".", "/", "~")) or len(parts) != 2 or "\\" in model


TORCH_DTYPES = {"float32": torch.float32, "bfloat16": torch.bfloat16, "float16": torch.float16}
DTYPES = ("auto", *TORCH_DTYPES)  # what a `dtype` param may say


def resolve_dtype(dtype: str, device: torch.device) -> torch.dtype:
    """`auto`: bf16 on CUDA, float32 on CPU; otherwise a torch dtype name."""
    if dtype == "auto":
        return torch.bfloat16 if device.type == "cuda" else torch.float32
    if dtype not in TORCH_DTYPES:
        raise ValueError(f"dtype must be one of {', '.join(DTYPES)}, not {dtype!r}")
    return TORCH_DTYPES[dtype]


def model_type(model: str, revision: str | None = None) -> str:
    """`model_type` of a checkpoint: a local directory's config.json, or the hub's config."""
    if is_local(model):
        path = Path(model)
        if not path.is_dir():
            raise InputError(path, "model directory not found")
        if not (path / "config.json").is_file():
            raise InputError(path, "no config.json: not a Hugging Face model directory")
        return str(read_json_object(path / "config.json").get("model_type"))
    from transformers import AutoConfig

    try:
        return AutoConfig.from_pretrained(model, revision=revision).model_type
    except (OSError, ValueError) as err:
        raise InputError(model, f"cannot load a model config from the hub ({err})") from err


def check_checkpoint(model: str, revision: str | None = None) -> None:
    """One-line `InputError` unless `model` (a dir or hub id) is a LLaVA-OneVision checkpoint."""
    found = model_type(model, revision)
    if found != MODEL_TYPE:
        raise InputError(model, f"not a LLaVA-OneVision checkpoint (model_type {found!r})")


def model_identity(model: str, revision: str | None) -> str:
    """Content identity of a checkpoint for resume fingerprints (no absolute paths).

    A local directory is hashed file by file (names relative to it, then bytes); a hub id
    is `id@revision` (pin `revision` to a commit sha for an exact identity).
    """
    if not is_local(model):
        return f"hub:{model}@{revision or 'main'}"
    return tree_sha256(model)
