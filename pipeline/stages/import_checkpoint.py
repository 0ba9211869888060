"""The `import-checkpoint` command (a user command, not a DAG stage): the released SplatTalk
checkpoints -> our model folders (docs/released.md).

`--splattalk` is the Lightning `.ckpt` of the 3D model, `--autoencoder` the `best_ckpt.pth`
saved through `nn.DataParallel`. Both are read with `torch.load(weights_only=True)` and no
extra allowed globals (`core.weights.load_torch_pickle`), converted with a strict one-to-one
key mapping, loaded into our modules with `strict=True`, then written as the folders
`train-splat` (`mode: released`) and `train-ae` write: `model.safetensors` + `config.json`
each. Nothing is written unless both convert; each folder appears whole or not at all.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from pipeline.autoencoder.model import Autoencoder, save_autoencoder
from pipeline.autoencoder.released import convert_autoencoder
from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.params import check, param
from pipeline.core.weights import load_torch_pickle
from pipeline.freesplat.model import build_model, save_model
from pipeline.freesplat.released_checkpoint import convert_splattalk


@dataclasses.dataclass
class ImportCheckpointParams:
    """The `import_checkpoint` section of params.yaml: what the checkpoint does not hold."""

    num_views: int = param(16, ge=2)  # the released cost-volume window (scannet/fvt)
    depth_multiplier: float = param(1.0, gt=0)  # backbone block scale; the tests' small: 0.06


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
    overrides = dataclasses.asdict(params)
    cfg, state = convert_splattalk(splattalk, load_torch_pickle(splattalk), **overrides)
    ae_config, ae_state = convert_autoencoder(autoencoder, load_torch_pickle(autoencoder))
    if ae_config.code_dim != cfg.code_dim:
        raise InputError(
            autoencoder,
            f"codes are {ae_config.code_dim}-d, the 3D model's are {cfg.code_dim}-d",
        )
    model = build_model(cfg)
    model.load_state_dict(state, strict=True)
    ae = Autoencoder(ae_config)
    ae.load_state_dict(ae_state, strict=True)
    with atomic_path(Path(out_splat)) as tmp:
        save_model(model.eval(), tmp)
    with atomic_path(Path(out_ae)) as tmp:
        tmp.mkdir()
        save_autoencoder(ae.eval(), tmp)
