"""Seeding and torch's thread count, set the same way by every stage that runs a model."""

from __future__ import annotations

import random

import numpy as np
import torch


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def set_torch_threads(threads: int) -> None:
    """Torch's intra-op threads; 0 keeps its default. Small CPU models (the demo's) run several
    times faster on 1 thread than on 2 on a 2-core machine (benchmarks/export.py measures it)."""
    if threads:
        torch.set_num_threads(threads)
