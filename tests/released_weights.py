"""The fixtures' weight rule (tests/fixtures/released/README.md), written from its text:
every tensor of a released state_dict regenerated from its full key name and shape."""

from __future__ import annotations

import hashlib
import re
from pathlib import Path

import numpy as np
import torch

FIXTURES = Path(__file__).parent / "fixtures" / "released"
SALT = "splattalk-parity-v1"
GAINS = (
    (r"^encoder\.to_gaussians\.", 2.3),
    (r"^encoder\.(cv_encoder|depth_decoder|cost_volume\.mlp)\.", 1.1),
    (r"^encoder\.(gru|weight_embedding|high_resolution_skip)\.", 0.6),
)


def seed_of(key: str) -> int:
    return int.from_bytes(hashlib.sha256(f"{SALT}:{key}".encode()).digest()[:8], "little")


def _gain(key: str) -> float:
    return next((g for pattern, g in GAINS if re.search(pattern, key)), 1.0)


def _ramp(d: int) -> np.ndarray:
    step = float(np.float32(1) / np.float32(d - 1))
    values = [step * i if i < d // 2 else 1 - step * (d - 1 - i) for i in range(d)]
    return np.asarray(values, dtype=np.float64).reshape(1, d, 1, 1)


def _pix_coords(n: int) -> np.ndarray:
    side = int(round(n**0.5))  # the fixtures' grids are square (8 x 8)
    y, x = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
    return np.stack([x.ravel() + 0.5, y.ravel() + 0.5, np.ones(n)])[None]


def rule_tensor(key: str, shape: tuple[int, ...]) -> torch.Tensor:
    """The rule's value for `key` (full released name) of `shape` (float32; int64 counters)."""
    if key.endswith(".num_batches_tracked"):
        return torch.zeros(shape, dtype=torch.int64)
    if re.search(r"(^|\.)linear_ramp_1d11$", key):
        value = _ramp(shape[1])
    elif re.search(r"(^|\.)pix_coords_13N$", key):
        value = _pix_coords(shape[2])
    elif re.search(r"(^|\.)projector\.eps$", key):
        value = np.full(shape, 1e-8)
    else:
        rng = np.random.default_rng(seed_of(key))
        if key.endswith(".running_mean"):
            value = rng.uniform(-0.2, 0.2, shape)
        elif key.endswith(".running_var"):
            value = 1 + rng.uniform(0.0, 0.5, shape)
        elif key.endswith(".bias"):
            value = rng.uniform(-0.1, 0.1, shape)
        elif key.endswith(".weight") and len(shape) == 1:
            value = 1 + rng.uniform(-0.2, 0.2, shape)
        else:
            fan_in = int(np.prod(shape[1:])) if key.endswith(".weight") else shape[-1]
            bound = _gain(key) * np.sqrt(3 / fan_in)
            value = rng.uniform(-bound, bound, shape)
    return torch.from_numpy(np.asarray(value).astype(np.float32))


def released_keys(name: str) -> dict[str, tuple[int, ...]]:
    """key -> shape of `<name>_released_keys.tsv` ('scalar' is shape ())."""
    shapes = {}
    for line in (FIXTURES / f"{name}_released_keys.tsv").read_text().splitlines():
        if line.startswith("#") or line.startswith("key\t"):
            continue
        key, shape = line.split("\t")[:2]
        shapes[key] = () if shape == "scalar" else tuple(int(s) for s in shape.split("x"))
    return shapes


def rule_state(shapes: dict[str, tuple[int, ...]]) -> dict[str, torch.Tensor]:
    return {key: rule_tensor(key, shape) for key, shape in shapes.items()}
