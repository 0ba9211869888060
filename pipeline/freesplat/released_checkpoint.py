"""The released SplatTalk Lightning checkpoint -> our `mode: released` model (docs/released.md).

Key mapping: our key = the released key without its `encoder.` prefix, one to one, except
the keys in `DROPPED` (modules the released code builds but never runs) and `CONSTANTS`
(buffers our code computes; each is checked against its formula, then dropped). Widths are
read from the tensors' shapes; `num_views`, near and far are not in the checkpoint and
keep the released configuration's values (16, 0.5, 15).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from pipeline.core.errors import InputError
from pipeline.core.weights import check_state_keys, load_torch_pickle
from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.model import SplatModel, build_model
from pipeline.freesplat.released import ReleasedFreeSplat

PREFIX = "encoder."
RELEASED_BACKBONE = (
    "tf_efficientnetv2_s.in21k_ft_in1k"  # timm's name for tf_efficientnetv2_s_in21ft1k
)
DROPPED = (r"^weight_embedding\.", r"^high_resolution_skip\.[1-4]\.")
CONSTANTS = (
    "cost_volume.linear_ramp_1d11",
    "cost_volume.backprojector.pix_coords_13N",
    "cost_volume.projector.eps",
)


def _constant_ok(key: str, value: Tensor) -> bool:
    """The buffer holds what the released code puts there (our code computes it itself)."""
    value = value.float()
    if key.endswith("linear_ramp_1d11"):
        ramp = torch.linspace(0, 1, value.shape[1]).reshape(1, -1, 1, 1)
        return value.shape == ramp.shape and torch.allclose(value, ramp, atol=1e-6)
    if key.endswith("pix_coords_13N"):  # rows (x + 0.5, y + 0.5, 1) of a pixel grid
        xy = value[0, :2]
        return value.dim() == 3 and bool((value[0, 2] == 1).all() and (xy % 1 == 0.5).all())
    return value.numel() == 1 and abs(float(value) - 1e-8) < 1e-12


def _infer_config(state: dict[str, Tensor], **overrides: Any) -> FreeSplatConfig:
    """Widths from the tensors' shapes (a missing tensor is a `KeyError`)."""
    head = state["to_gaussians.1.weight"]
    latent = head.shape[1]
    values = dict(
        mode="released",
        backbone=RELEASED_BACKBONE,
        pretrained=False,
        latent_dim=latent,
        code_dim=head.shape[0] - 2 - 7 - 27,  # opacity, unused, scale, rotation, SH degree 2
        num_planes=state["cv_encoder.convs.ds_conv_0.conv1.weight"].shape[1],
        depth_candidates=state["depth_decoder.conv_depth.0.1.weight"].shape[0],
        matching_hidden=state["cost_volume.mlp.net.0.weight"].shape[0],
        cv_channels=[
            state[f"cv_encoder.convs.ds_conv_{i}.conv1.weight"].shape[0] for i in range(4)
        ],
        decoder_channels=[
            state[f"depth_decoder.convs.in_conv_{i}1.0.conv1.weight"].shape[0] for i in (3, 2, 1, 0)
        ],
        pe_octaves=(state["gru.mlp_n.0.weight"].shape[1] - 2 * latent) // 4,
        color_from_pixels=False,
    )
    return FreeSplatConfig.from_dict({**values, **overrides}, "released checkpoint")


def convert_splattalk(
    path: Path, checkpoint: Any, **overrides: Any
) -> tuple[FreeSplatConfig, dict[str, Tensor]]:
    """(config, our state dict) from a loaded Lightning checkpoint `{"state_dict": ...}`;
    `overrides` set config values the checkpoint does not hold (num_views, the backbone's
    depth_multiplier). Any key that does not map is a one-line `InputError` naming `path`."""
    if not isinstance(checkpoint, dict) or not isinstance(checkpoint.get("state_dict"), dict):
        raise InputError(path, "not a Lightning checkpoint (no 'state_dict' mapping)")
    released = checkpoint["state_dict"]
    foreign = [k for k in released if not str(k).startswith(PREFIX)]
    state: dict[str, Tensor] = {}
    for key, value in released.items():
        if key in foreign or not isinstance(value, Tensor):
            continue
        ours = key[len(PREFIX) :]
        if ours in CONSTANTS:
            if not _constant_ok(ours, value):
                raise InputError(path, f"{key} is not the constant the released code builds")
        elif not any(re.search(p, ours) for p in DROPPED):
            state[ours] = value.float() if value.is_floating_point() else value
    try:
        cfg = _infer_config(state, **overrides)
    except KeyError as err:
        missing = f"{PREFIX}{err.args[0]}"
        raise InputError(path, f"not a released SplatTalk checkpoint (no {missing})") from err
    expected = ReleasedFreeSplat(cfg).state_dict()
    unexpected = {f"(not {PREFIX}*) {k}": torch.empty(0) for k in foreign}
    check_state_keys(path, {**state, **unexpected}, expected)
    return cfg, state


def load_released_splat(path: Path, **overrides: Any) -> SplatModel:
    """The released Lightning checkpoint at `path` (read weights-only) as our `mode: released`
    model, loaded strictly, in eval mode; `overrides` as for `convert_splattalk`."""
    cfg, state = convert_splattalk(path, load_torch_pickle(path), **overrides)
    model = build_model(cfg)
    model.load_state_dict(state, strict=True)
    return model.eval()
