"""The FreeSplat model with a language head: posed context views -> 3D Gaussians.

encoder -> cost volume (1/4) -> depth network -> per-pixel triplets -> PTF -> Gaussian head.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import torch
from safetensors.torch import save_file
from torch import Tensor, nn

from pipeline.artifacts.trained_scenes import TRAIN_SCENES
from pipeline.core.errors import InputError, first_line
from pipeline.core.ownership import folder_of
from pipeline.core.weights import load_weights, read_json_object
from pipeline.freesplat.config import FreeSplatConfig
from pipeline.freesplat.cost_volume import CostVolume, select_sources
from pipeline.freesplat.depth import DepthNet
from pipeline.freesplat.encoder import ImageEncoder
from pipeline.freesplat.fusion import TripletFusion, view_triplets
from pipeline.freesplat.gaussian_head import GaussianHead, Gaussians
from pipeline.freesplat.geometry import scale_intrinsics
from pipeline.freesplat.released import ReleasedFreeSplat

WEIGHTS = "model.safetensors"
CONFIG = "config.json"


class FreeSplat(nn.Module):
    def __init__(self, cfg: FreeSplatConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = ImageEncoder(cfg)
        channels = self.encoder.channels
        self.cost_volume = CostVolume(cfg, channels[1])
        self.depth = DepthNet(cfg, channels)
        self.fusion = TripletFusion(cfg)
        self.head = GaussianHead(cfg)

    def forward(self, rgb: Tensor, K: Tensor, c2w: Tensor) -> tuple[Gaussians, Tensor]:
        """rgb [V, 3, H, W] in [0, 1], K [V, 3, 3] pixel intrinsics, c2w [V, 4, 4].

        Returns the fused Gaussians and the predicted depth of every view [V, H, W].
        """
        size = rgb.shape[-2:]
        feats, skip = self.encoder(rgb)  # strides 2..32; [V, L, H, W]
        quarter = feats[1]
        K4 = scale_intrinsics(K, quarter.shape[-1] / size[1], quarter.shape[-2] / size[0])
        sources = select_sources(c2w, self.cfg.num_views)  # [V, S]
        cost = self.cost_volume(quarter, K4, c2w, sources)  # [V, D, H/4, W/4]
        depth = self.depth(cost, feats, size)
        fused = self.fusion(view_triplets(depth, skip, K, c2w, rgb), K, c2w, size)
        return self.head(fused), depth.depth


SplatModel = FreeSplat | ReleasedFreeSplat


def build_model(cfg: FreeSplatConfig) -> SplatModel:
    """The architecture `cfg.mode` names, randomly initialised (backbone as `cfg.pretrained`)."""
    return ReleasedFreeSplat(cfg) if cfg.mode == "released" else FreeSplat(cfg)


def with_fusion_thresholds(model: SplatModel, rel: float | None, absolute: float | None
                           ) -> SplatModel:
    """`model`, in place, fusing views at other PTF thresholds (None keeps the trained one).

    The thresholds are not learnt. A scene is exported from many more views than a training
    step sees (16 vs 4 here, 100 in the paper), and where a model's depth is off by more than
    the threshold, each view adds its own copy of a surface: floaters (docs/learning.md)."""
    changes = {name: value for name, value in (("fusion_rel_threshold", rel),
                                               ("fusion_abs_threshold", absolute))
               if value is not None}
    for module in model.modules() if changes else ():
        if isinstance(getattr(module, "cfg", None), FreeSplatConfig):
            module.cfg = dataclasses.replace(module.cfg, **changes)
    return model


# The weights, the config, and which scenes train-splat trained it on (train_scenes.txt).
MODEL_FOLDER = folder_of("a 3D model folder", [WEIGHTS, CONFIG, TRAIN_SCENES], CONFIG)


def save_model(model: SplatModel, out: Path) -> None:
    """`model.safetensors` + `config.json` in the folder `out`."""
    out.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    save_file(state, str(out / WEIGHTS))
    (out / CONFIG).write_text(json.dumps(model.cfg.to_dict(), indent=2) + "\n")


def load_model(folder: Path, device: torch.device | str = "cpu") -> SplatModel:
    """The model saved by `save_model` (the backbone is built without downloading weights);
    a garbled config.json, a truncated or foreign weights file is a one-line `InputError`."""
    values = read_json_object(folder / CONFIG)
    try:
        cfg = FreeSplatConfig.from_dict({**values, "pretrained": False}, str(folder / CONFIG))
        model = build_model(cfg)
    except (TypeError, ValueError) as err:  # values of the wrong type or size
        raise InputError(folder / CONFIG, f"not a splat model config ({first_line(err)})") from err
    model.load_state_dict(load_weights(folder / WEIGHTS))
    return model.to(device)
