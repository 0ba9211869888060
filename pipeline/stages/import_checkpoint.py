"""The `import-checkpoint` command (a user command, not a DAG stage): the released SplatTalk
checkpoints -> our model folders (docs/released.md).

`--splattalk` is the Lightning `.ckpt` of the 3D model, `--autoencoder` the `best_ckpt.pth`
saved through `nn.DataParallel`. Both are read without running anything in them
(`core.weights.load_torch_pickle`: globals outside torch's weights-only allow-list become
inert placeholders, so a torch 2.1 Lightning file with its pickled scheduler loads, and
only the tensors under `state_dict` are kept), converted with a strict one-to-one
key mapping, loaded into our modules with `strict=True`, then written as the folders
`train-splat` (`mode: released`) and `train-ae` write: `model.safetensors` + `config.json`
each. Nothing is written unless both convert, and the two folders appear together or not
at all. A folder that already holds a model is replaced only with `force`, and is then kept
as `<folder>.bak<N>` (never overwritten); anything else at an output path is refused. The
DAG's train stages convert through the same loaders when the `released` params name the
files.
"""

from __future__ import annotations

import contextlib
import dataclasses
from pathlib import Path

from pipeline.artifacts.released import ImportCheckpointParams
from pipeline.autoencoder.model import AE_FOLDER, save_autoencoder
from pipeline.autoencoder.released import load_released_autoencoder
from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.ownership import OutputKind, distinct_outputs
from pipeline.core.params import check
from pipeline.freesplat.model import MODEL_FOLDER, save_model
from pipeline.freesplat.released_checkpoint import load_released_splat

__all__ = ["ImportCheckpointParams", "run"]


def _check_replaceable(out: Path, kind: OutputKind, force: bool) -> None:
    """A one-line error when `out` holds a model (of `kind`) and `force` is not given, or
    holds anything that is not of `kind`."""
    kind.check(out)
    if out.is_dir() and kind.recognises(out) and not force:
        raise InputError(out, "holds a model already; --force replaces it (keeping a backup)")


def run(
    params: ImportCheckpointParams,
    splattalk: Path,
    autoencoder: Path,
    out_splat: Path,
    out_ae: Path,
    force: bool = False,
) -> list[Path]:
    """Convert both checkpoints and write `out_splat` and `out_ae`; returns the backups kept
    of the models they replaced."""
    check(params, "import_checkpoint params")
    splattalk, autoencoder = Path(splattalk), Path(autoencoder)
    out_splat, out_ae = Path(out_splat), Path(out_ae)
    distinct_outputs(out_splat, out_ae)
    for out, kind in ((out_splat, MODEL_FOLDER), (out_ae, AE_FOLDER)):
        _check_replaceable(out, kind, force)
    model = load_released_splat(splattalk, **dataclasses.asdict(params))
    ae = load_released_autoencoder(autoencoder)
    if ae.config.code_dim != model.cfg.code_dim:
        raise InputError(
            autoencoder,
            f"codes are {ae.config.code_dim}-d, the 3D model's are {model.cfg.code_dim}-d",
        )
    backups: list[Path] = []
    with contextlib.ExitStack() as stack:  # both renamed into place only once both are written
        splat_tmp = stack.enter_context(atomic_path(out_splat, MODEL_FOLDER, backups))
        ae_tmp = stack.enter_context(atomic_path(out_ae, AE_FOLDER, backups))
        save_model(model, splat_tmp)
        ae_tmp.mkdir()
        save_autoencoder(ae, ae_tmp)
    return backups
