"""Device choice and seeding shared by every stage."""

from __future__ import annotations

import random

import numpy as np
import torch


def resolve_device(device: str) -> torch.device:
    """`auto` picks CUDA when present, else CPU; `cuda` without a GPU is an error."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ValueError("--device cuda was asked for but no CUDA device is available")
    return torch.device(device)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def set_torch_threads(threads: int) -> None:
    """Torch's intra-op threads; 0 keeps its default. Small CPU models (the demo's) run several
    times faster on 1 thread than on 2 on a 2-core machine (benchmarks/export.py measures it)."""
    if threads:
        torch.set_num_threads(threads)
