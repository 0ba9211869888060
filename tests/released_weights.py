"""The fixtures' weight rule (tests/fixtures/released/README.md), written from its text:
every tensor of a released state_dict regenerated from its full key name and shape."""

from __future__ import annotations

import hashlib
import itertools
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


def small_encoder_keys(num_views: int, code_dim: int = 256) -> dict[str, tuple[int, ...]]:
    """The released key list of the fixtures' small encoder (487 keys): the converted
    model's keys under `encoder.`, plus the keys the conversion drops, with the shapes of
    `encoder_released_keys.tsv` (the candidate-dependent ramp at 16 planes); `code_dim` is
    the width of the head's feature slot (released: 256)."""
    from pipeline.freesplat.config import FreeSplatConfig
    from pipeline.freesplat.released import ReleasedFreeSplat

    cfg = FreeSplatConfig(mode="released", pretrained=False, depth_multiplier=0.06,
                          num_views=num_views, num_planes=16, depth_candidates=16,
                          code_dim=code_dim)  # fmt: skip
    shapes = {
        f"encoder.{k}": tuple(v.shape) for k, v in ReleasedFreeSplat(cfg).state_dict().items()
    }
    full = released_keys("encoder")
    dropped = [
        k for k in full if re.match(r"encoder\.(weight_embedding|high_resolution_skip\.[1-4])\.", k)
    ]
    shapes.update({k: full[k] for k in dropped})
    shapes["encoder.cost_volume.linear_ramp_1d11"] = (1, 16, 1, 1)
    shapes["encoder.cost_volume.backprojector.pix_coords_13N"] = full[
        "encoder.cost_volume.backprojector.pix_coords_13N"
    ]
    shapes["encoder.cost_volume.projector.eps"] = full["encoder.cost_volume.projector.eps"]
    return shapes


def autoencoder_keys(
    in_dim: int, encoder_dims: list[int], decoder_dims: list[int]
) -> dict[str, tuple[int, ...]]:
    """The key list of a released autoencoder saved through `nn.DataParallel`: encoder
    Linear layers at `module.encoder.{0,3,6,..}` with BatchNorm after each but the last,
    decoder Linear layers at `module.decoder.{0,2,4,..}`, the last back to `in_dim`."""
    shapes: dict[str, tuple[int, ...]] = {}
    widths = [in_dim, *encoder_dims]
    for n, (inp, out) in enumerate(itertools.pairwise(widths)):
        shapes |= {f"module.encoder.{3 * n}.weight": (out, inp),
                   f"module.encoder.{3 * n}.bias": (out,)}  # fmt: skip
        if n < len(encoder_dims) - 1:
            for k in ("weight", "bias", "running_mean", "running_var"):
                shapes[f"module.encoder.{3 * n + 1}.{k}"] = (out,)
            shapes[f"module.encoder.{3 * n + 1}.num_batches_tracked"] = ()
    widths = [encoder_dims[-1], *decoder_dims, in_dim]
    for n, (inp, out) in enumerate(itertools.pairwise(widths)):
        shapes |= {f"module.decoder.{2 * n}.weight": (out, inp),
                   f"module.decoder.{2 * n}.bias": (out,)}  # fmt: skip
    return shapes


def lightning_checkpoint(state: dict[str, torch.Tensor]) -> dict:
    """A Lightning-style checkpoint around `state`, with the other entries Lightning writes
    (plain data: counters, loop and callback state, Adam and OneCycleLR states)."""
    first = next(v for v in state.values() if v.is_floating_point())
    param = torch.nn.Parameter(first.clone())
    optimizer = torch.optim.Adam([param], lr=1e-4)
    param.grad = torch.ones_like(param)
    optimizer.step()
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=1e-4, total_steps=10)
    return {
        "epoch": 75,
        "global_step": 44700,
        "pytorch-lightning_version": "2.0.0",
        "state_dict": state,
        "loops": {"fit_loop": {"state_dict": {}, "epoch_progress": {"total": {"ready": 76}}}},
        "callbacks": {
            "ModelCheckpoint{'monitor': None}": {"best_model_path": "", "best_model_score": None}
        },
        "optimizer_states": [optimizer.state_dict()],
        "lr_schedulers": [scheduler.state_dict()],
    }


def torch21_lightning_checkpoint(state: dict[str, torch.Tensor], payload: object = None) -> dict:
    """`lightning_checkpoint` as torch 2.1.2 + Lightning wrote it: torch 2.1's OneCycleLR kept
    its `anneal_func` as a bound method in its state dict, so the `lr_schedulers` entry
    pickles the scheduler object itself (and through it the optimizer); `hyper_parameters`
    holds `payload` (an object whose unpickling would run code, for the safety tests)."""
    checkpoint = lightning_checkpoint(state)
    param = torch.nn.Parameter(torch.zeros(2))
    optimizer = torch.optim.Adam([param], lr=1e-4)
    scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=1e-4, total_steps=10)
    # a bound method, as torch 2.1's `anneal_func` (`_annealing_cos`) was
    checkpoint["lr_schedulers"] = [scheduler.state_dict() | {"anneal_func": scheduler.get_lr}]
    checkpoint["hyper_parameters"] = {"optimizer_class": torch.optim.Adam, "cfg": payload}
    return checkpoint
