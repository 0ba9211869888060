"""The token autoencoder: D -> C on the unit sphere -> D (SplatTalk; docs/autoencoder.md).

The 3D language field learns the C-dim codes; at question time `decode` maps codes back
to the LLM's token space. Saved as `model.safetensors` + `config.json` (nothing pickled).

Later stages use three calls: `load_autoencoder(ae_dir)`, `model.encode(tokens)`,
`model.decode(codes)`; `decode_codes(ae_dir, codes)` does the last for numpy codes (a
Gaussians file's `code` column) in one call.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from torch import nn

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError, first_line
from pipeline.core.ownership import SAFETENSORS, folder_of, json_with
from pipeline.core.weights import load_weights, read_json_object

WEIGHTS = "model.safetensors"
CONFIG = "config.json"
FORMAT = "splattalk-autoencoder"
CONFIG_FILE = json_with("an autoencoder config", "format", "version", "config")
# train-ae's folder: the model, its config, and the held-out scores train-ae writes beside them
AE_FOLDER = folder_of("an autoencoder folder", [WEIGHTS, CONFIG, "metrics.json"], CONFIG)
VERSION = 1


@dataclasses.dataclass
class AutoencoderConfig:
    """Widths of the autoencoder; the defaults are the paper's (D = 3584 for LLaVA-OV-7B)."""

    in_dim: int = 3584  # D, the LLM's hidden size
    encoder_dims: tuple[int, ...] = (2048, 1024, 512, 256)  # the last one is the code size C
    decoder_dims: tuple[int, ...] = (512, 1024, 2048)
    eps: float = 1e-8  # guards the L2 normalisation (the released code has none)

    def __post_init__(self) -> None:
        self.encoder_dims = tuple(int(d) for d in self.encoder_dims)
        self.decoder_dims = tuple(int(d) for d in self.decoder_dims)
        if self.in_dim < 1 or not self.encoder_dims or min(self.encoder_dims) < 1:
            raise ValueError("in_dim and every encoder width must be positive (at least one)")
        if self.decoder_dims and min(self.decoder_dims) < 1:
            raise ValueError("every decoder width must be positive")

    @property
    def code_dim(self) -> int:
        return self.encoder_dims[-1]


def _encoder(config: AutoencoderConfig) -> nn.Sequential:
    """Linear D->e0, then (BatchNorm, GELU, Linear) for each further width."""
    layers: list[nn.Module] = [nn.Linear(config.in_dim, config.encoder_dims[0])]
    for width_in, width_out in zip(config.encoder_dims, config.encoder_dims[1:], strict=False):
        layers += [nn.BatchNorm1d(width_in), nn.GELU(), nn.Linear(width_in, width_out)]
    return nn.Sequential(*layers)


def _decoder(config: AutoencoderConfig) -> nn.Sequential:
    """Linear C->d0, then (GELU, Linear) through the widths and out to D; no output activation."""
    widths = (config.code_dim, *config.decoder_dims, config.in_dim)
    layers: list[nn.Module] = [nn.Linear(widths[0], widths[1])]
    for width_in, width_out in zip(widths[1:], widths[2:], strict=False):
        layers += [nn.GELU(), nn.Linear(width_in, width_out)]
    return nn.Sequential(*layers)


class Autoencoder(nn.Module):
    """tokens [N, D] -> codes [N, C] with |code| = 1 -> tokens [N, D]."""

    def __init__(self, config: AutoencoderConfig, token_source: dict[str, Any] | None = None):
        super().__init__()
        self.config = config
        self.token_source = dict(token_source or {})  # the VLM the tokens came from
        self.encoder = _encoder(config)
        self.decoder = _decoder(config)

    def encode(self, tokens: torch.Tensor) -> torch.Tensor:
        """[N, D] -> [N, C], every row divided by its L2 norm (codes on the unit sphere)."""
        hidden = self.encoder(tokens)
        return hidden / (hidden.norm(dim=-1, keepdim=True) + self.config.eps)

    def decode(self, codes: torch.Tensor) -> torch.Tensor:
        """[N, C] -> [N, D]; codes are used as given (not renormalised), as the released code."""
        return self.decoder(codes)

    def forward(self, tokens: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        codes = self.encode(tokens)
        return codes, self.decode(codes)


def reconstruction_loss(recon: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """MSE + (1 - cosine), the cosine taken per token vector (`train_ae.loss: ours`)."""
    cosine = F.cosine_similarity(recon, target, dim=-1)
    return F.mse_loss(recon, target) + (1.0 - cosine).mean()


def released_loss(recon: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """The released training script's loss (`train_ae.loss: released`), in its order of
    operations: the mean squared error over every element plus 1 - the mean of one cosine per
    channel, each taken down the batch (dim 0), both weighted 1. It depends on which tokens
    share a batch."""
    squared_error = ((recon - target) ** 2).mean()
    cosine = F.cosine_similarity(recon, target, dim=0)
    return squared_error + (1 - cosine.mean())


# `train_ae.loss`: the loss of a batch [B, D] of reconstructions and their tokens
LOSSES = {"ours": reconstruction_loss, "released": released_loss}


def save_autoencoder(model: Autoencoder, ae_dir: Path) -> None:
    """Write `model.safetensors` and `config.json` into `ae_dir`, each atomically."""
    ae_dir = Path(ae_dir)
    config = {
        "format": FORMAT,
        "version": VERSION,
        "config": dataclasses.asdict(model.config),
        "token_source": model.token_source,
    }
    state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
    with atomic_path(ae_dir / WEIGHTS, SAFETENSORS) as tmp:
        save_file(state, str(tmp))
    with atomic_path(ae_dir / CONFIG, CONFIG_FILE) as tmp:
        tmp.write_text(json.dumps(config, indent=2, sort_keys=True) + "\n")


def read_config(ae_dir: Path) -> tuple[AutoencoderConfig, dict[str, Any]]:
    """The model config and the token source recorded in `ae_dir/config.json`."""
    path = Path(ae_dir) / CONFIG
    if not path.is_file():
        raise InputError(path, "autoencoder config not found (run train-ae first)")
    data = read_json_object(path)
    if data.get("format") != FORMAT:
        raise InputError(path, f"not an autoencoder config (format {data.get('format')!r})")
    try:
        return AutoencoderConfig(**data["config"]), dict(data.get("token_source") or {})
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise InputError(path, f"unreadable autoencoder config ({first_line(err)})") from err


def load_autoencoder(ae_dir: Path | str, device: torch.device | str = "cpu") -> Autoencoder:
    """The trained autoencoder in `ae_dir`, in eval mode on `device` (BatchNorm running stats)."""
    ae_dir = Path(ae_dir)
    config, token_source = read_config(ae_dir)
    weights = ae_dir / WEIGHTS
    if not weights.is_file():
        raise InputError(weights, "autoencoder weights not found (run train-ae first)")
    model = Autoencoder(config, token_source)
    state = load_weights(weights)
    try:
        model.load_state_dict(state)
    except RuntimeError as err:  # wrong keys or shapes
        raise InputError(weights, f"weights do not match config.json ({first_line(err)})") from err
    return model.to(device).eval()


def decode_codes(
    ae_dir: Path | str, codes: np.ndarray, device: torch.device | str = "cpu"
) -> np.ndarray:
    """Codes [N, C] (rows of a Gaussians file's `code` column) -> the LLM's tokens [N, D]
    float32, by the autoencoder in `ae_dir`; codes are decoded as given, not renormalised,
    as `ask` and `answer` do."""
    model = load_autoencoder(ae_dir, device)
    codes = np.asarray(codes, dtype=np.float32)
    if codes.ndim != 2 or codes.shape[1] != model.config.code_dim:
        raise InputError(
            ae_dir, f"codes are {list(codes.shape)}, it decodes [N, {model.config.code_dim}]"
        )
    with torch.no_grad():
        return model.decode(torch.from_numpy(codes).to(device)).float().cpu().numpy()
