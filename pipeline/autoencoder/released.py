"""The released autoencoder (`best_ckpt.pth`, saved through `nn.DataParallel`) -> ours
(docs/released.md).

Key mapping: our key = the released key without its `module.` prefix, one to one (the
layer indices already agree). Widths are read from the shapes; the released decoder's last
hidden width is the input of its output layer, so our `decoder_dims` are the hidden widths
but that repeated one. `eps` is 0: the released code divides by the norm alone.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from torch import Tensor

from pipeline.autoencoder.model import Autoencoder, AutoencoderConfig
from pipeline.core.errors import InputError
from pipeline.core.weights import check_state_keys, load_torch_pickle

PREFIX = "module."


def _linear_outputs(state: dict[str, Tensor], part: str, step: int) -> list[int]:
    """Output widths of the Linear layers `<part>.0`, `<part>.<step>`, ... in order."""
    widths, index = [], 0
    while f"{part}.{index}.weight" in state:
        widths.append(state[f"{part}.{index}.weight"].shape[0])
        index += step
    return widths


def convert_autoencoder(path: Path, checkpoint: Any) -> tuple[AutoencoderConfig, dict[str, Tensor]]:
    """(config, our state dict) from the loaded `best_ckpt.pth`; any key that does not map
    is a one-line `InputError` naming `path`."""
    if isinstance(checkpoint, dict) and isinstance(checkpoint.get("state_dict"), dict):
        checkpoint = checkpoint["state_dict"]
    if not isinstance(checkpoint, dict) or not all(
        isinstance(v, Tensor) for v in checkpoint.values()
    ):
        raise InputError(path, "not an autoencoder state_dict (a mapping of tensors)")
    state = {k[len(PREFIX) :] if k.startswith(PREFIX) else f"(no {PREFIX}) {k}": v
             for k, v in checkpoint.items()}  # fmt: skip
    encoder = _linear_outputs(state, "encoder", 3)
    decoder = _linear_outputs(state, "decoder", 2)
    if not encoder or len(decoder) < 2 or "encoder.0.weight" not in state:
        raise InputError(path, "not a released autoencoder (no module.encoder.0 / decoder layers)")
    config = AutoencoderConfig(
        in_dim=state["encoder.0.weight"].shape[1],
        encoder_dims=tuple(encoder),
        decoder_dims=tuple(decoder[:-1]),
        eps=0.0,
    )
    check_state_keys(path, state, Autoencoder(config).state_dict())
    return config, state


def load_released_autoencoder(path: Path) -> Autoencoder:
    """The released `best_ckpt.pth` at `path` (read weights-only) as our autoencoder, loaded
    strictly, in eval mode."""
    config, state = convert_autoencoder(path, load_torch_pickle(path))
    model = Autoencoder(config)
    model.load_state_dict(state, strict=True)
    return model.eval()
