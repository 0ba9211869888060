"""The `import-checkpoint` command (a user command, not a DAG stage): the released SplatTalk
checkpoints -> our model folders (docs/released.md).

`--splattalk` is the Lightning `.ckpt` of the 3D model, `--autoencoder` the `best_ckpt.pth`
saved through `nn.DataParallel`. Both are read with `torch.load(weights_only=True)` and no
extra allowed globals (`core.weights.load_torch_pickle`), converted with a strict one-to-one
key mapping, loaded into our modules with `strict=True`, then written as the folders
`train-splat` (`mode: released`) and `train-ae` write: `model.safetensors` + `config.json`
each. Nothing is written unless both convert; each folder appears whole or not at all.
The DAG's train stages convert through the same loaders when the `released` params name
the files.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pipeline.artifacts.released import ImportCheckpointParams
from pipeline.autoencoder.model import save_autoencoder
from pipeline.autoencoder.released import load_released_autoencoder
from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.params import check
from pipeline.freesplat.model import save_model
from pipeline.freesplat.released_checkpoint import load_released_splat

__all__ = ["ImportCheckpointParams", "run"]


def run(
    params: ImportCheckpointParams,
    splattalk: Path,
    autoencoder: Path,
    out_splat: Path,
    out_ae: Path,
) -> None:
    """Convert both checkpoints and write `out_splat` and `out_ae`."""
    check(params, "import_checkpoint params")
    splattalk, autoencoder = Path(splattalk), Path(autoencoder)
    model = load_released_splat(splattalk, **dataclasses.asdict(params))
    ae = load_released_autoencoder(autoencoder)
    if ae.config.code_dim != model.cfg.code_dim:
        raise InputError(
            autoencoder,
            f"codes are {ae.config.code_dim}-d, the 3D model's are {model.cfg.code_dim}-d",
        )
    with atomic_path(Path(out_splat)) as tmp:
        save_model(model, tmp)
    with atomic_path(Path(out_ae)) as tmp:
        tmp.mkdir()
        save_autoencoder(ae, tmp)
