"""The `export-gaussians` stage: the trained splat model -> `data/gaussians/<scene>.parquet`.

Per scene, the context views of `data/views/<scene>.zarr` (its `context` rows: the `count`
frames sample-frames spaced uniformly, however large the store's pool) are the model's
context; its fused
Gaussians go to `<scene>.parquet` (docs/design.md schema; metadata `model` = SHA-256 of the
checkpoint weights, `fingerprint` = what the scene was built from) and `<scene>.ply` (the
standard 3DGS layout, SH turned into world space), and a preview PNG of a few views
(`pipeline.freesplat.previews`) to the previews folder. Colour in the table is the
view-independent SH DC term, SH_C0 * sh_dc + 0.5 clipped to [0, 1].

Per scene atomic and resumable: the three files are written to temporaries and renamed into
place only when all are written (the stamped Parquet last), so they appear together or not
at all; a scene whose Parquet (complete, `is_done`), PLY and preview carry the expected
fingerprints is skipped. Under `torchrun`, rank r of W takes
scenes[r::W]; with `--prune`, rank 0 removes the files of scenes
whose views are gone.
"""

from __future__ import annotations

import contextlib
import dataclasses
import zlib
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import torch

from pipeline.artifacts.gaussians import SH_C0, GaussianTable, write_parquet, write_ply
from pipeline.artifacts.scene_files import scene_paths
from pipeline.artifacts.views import Views, read_views
from pipeline.core.atomic import atomic_path, output_root, prune_stale
from pipeline.core.distributed import Shard, device_for_rank
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import file_sha256, fingerprint, is_done
from pipeline.core.ownership import STAMPED_FILE, distinct_outputs
from pipeline.core.params import check, fingerprint_values, param
from pipeline.core.progress import StageTimer, track
from pipeline.core.torch_setup import set_torch_threads
from pipeline.freesplat import gaussian_head
from pipeline.freesplat.data import context_indices
from pipeline.freesplat.model import (
    CONFIG,
    WEIGHTS,
    SplatModel,
    load_model,
    with_fusion_thresholds,
)
from pipeline.freesplat.previews import preview_image, write_preview
from pipeline.freesplat.render import render, sh_basis

VERSION = 2  # 2: the Parquet gained gaussian_id (older exports are rewritten)
OUTPUT_SUFFIXES = (".parquet", ".ply", ".png")


VIEW_ORDERS = ("ascending", "released")


@dataclasses.dataclass
class ExportGaussiansParams:
    """The `export_gaussians` section of params.yaml: the previews, and PTF's thresholds at
    export (the model always takes a scene's context views, 100 uniform ones in the paper)."""

    preview_views: int = param(3, ge=1)  # rows of the preview, uniform over the scene's frames
    preview_scale: int = param(4, ge=1)  # nearest-neighbour upscaling of each panel (32 -> 128)
    threads: int = param(0, ge=0)  # torch intra-op threads, 0 = torch's default; demo: 1
    # None: the model's own (released: 0.05 and 0.1 m)
    fusion_rel_threshold: float | None = param(None, ge=0, released=None)
    fusion_abs_threshold: float | None = param(None, ge=0, released=None)  # metres
    # the context views fused in ascending order (ascending) | from a random one, wrapping
    # round (released: its linspace from a random start)
    view_order: str = param("ascending", choices=VIEW_ORDERS, released="released",
                            quiet_default=True)  # fmt: skip


def first_view(params: ExportGaussiansParams, scene_id: str, n_views: int) -> int:
    """Which context view fusion starts from: 0, or (released) one drawn from a generator
    seeded with the scene id's CRC32, uniform over the views."""
    if params.view_order == "ascending":
        return 0
    return int(np.random.default_rng(zlib.crc32(scene_id.encode())).integers(n_views))


def load_splat_model(folder: Path, device: torch.device) -> tuple[SplatModel, str]:
    """The trained model in eval mode and the SHA-256 of its weights file."""
    folder = Path(folder)
    missing = [name for name in (WEIGHTS, CONFIG) if not (folder / name).is_file()]
    if missing:
        raise InputError(folder, f"no trained splat model ({', '.join(missing)} missing)")
    try:
        model = load_model(folder, device)
    except RuntimeError as err:  # load_state_dict: weights that do not fit the config
        raise InputError(folder / WEIGHTS, "weights do not match config.json") from err
    return model.eval(), file_sha256(folder / WEIGHTS)


def check_views(path: Path, views: Views) -> None:
    """A views store whose `scene_id` is not its file name is a one-line error: the Gaussians
    file is named after the store and carries the id in its metadata."""
    if views.scene_id != path.stem:
        raise InputError(path, f"scene_id attribute is {views.scene_id!r}, not {path.stem!r}")


def view_tensors(views: Views, device: torch.device) -> tuple[torch.Tensor, ...]:
    """rgb [F, 3, h, w] in [0, 1], K [F, 3, 3] and c2w [F, 4, 4] as float32 on `device`."""
    rgb = torch.from_numpy(views.rgb).permute(0, 3, 1, 2).float() / 255
    K, c2w = (torch.from_numpy(a).float() for a in (views.K, views.c2w))
    return rgb.to(device), K.to(device), c2w.to(device)


def world_sh(sh: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:
    """SH [N, M, 3] in each Gaussian's frame (frame-to-world rotations [N, 3, 3]) -> the same
    function of the world view direction, as viewers evaluate it.

    Each degree's span is closed under rotation, so fitting on M or more generic directions
    is exact: c_world = pinv(B(d)) B(R^T d) c_local, in float64.
    """
    n, m, _ = sh.shape
    degree = int(m**0.5) - 1
    count = 2 * m  # a Fibonacci sphere: well spread, so B(d) is well conditioned
    z = 1 - (2 * torch.arange(count, dtype=torch.float64) + 1) / count
    phi = torch.arange(count, dtype=torch.float64) * np.pi * (3 - 5**0.5)
    r = (1 - z * z).sqrt()
    dirs = torch.stack([r * phi.cos(), r * phi.sin(), z], dim=-1).to(sh.device)  # [S, 3]
    local = dirs @ frame.double()  # [N, S, 3]: (R^T d)^T, as render.sh_colors
    basis_local = sh_basis(local.reshape(-1, 3), degree).reshape(n, count, m)
    fit = torch.linalg.pinv(sh_basis(dirs, degree))  # [M, S]
    return (fit @ basis_local @ sh.double()).float()


def table_gaussians(g: gaussian_head.Gaussians) -> tuple[GaussianTable, np.ndarray]:
    """The model's Gaussians as the file contract, and the world-space SH above degree 0
    [N, M - 1, 3] for the PLY."""
    colors = (SH_C0 * g.sh[:, 0] + 0.5).clamp(0, 1)
    arrays = {
        "means": g.means,
        "quats": g.quats,
        "scales": g.scales,
        "opacities": g.opacities,
        "colors": colors,
        "codes": g.codes,
    }
    sh_rest = world_sh(g.sh, g.frame)[:, 1:]
    table = GaussianTable(**{k: v.detach().cpu().numpy() for k, v in arrays.items()})
    return table, sh_rest.cpu().numpy()


def write_together(writers: list[tuple[Path, Callable[[Path], None]]]) -> None:
    """Call each `write(tmp)` on a temporary beside its `final`, then rename all into place in
    list order (last: the file whose stamp marks the set done); a failure in any write
    removes every temporary and is a one-line `InputError` naming the file (disk full...)."""
    with contextlib.ExitStack() as stack:
        temps = [
            stack.enter_context(atomic_path(final, STAMPED_FILE)) for final, _ in reversed(writers)
        ]
        for (final, write), tmp in zip(writers, reversed(temps), strict=True):
            try:
                write(tmp)
            except OSError as err:
                raise InputError(final, f"cannot write it ({err.strerror or err})") from err


def run(
    params: ExportGaussiansParams,
    views_dir: Path,
    splat_dir: Path,
    out: Path,
    previews_dir: Path,
    device: str = "auto",
    only_scene: str | None = None,
    shard: Shard | None = None,
    prune: bool = False,
) -> list[Path]:
    """`<out>/<scene>.parquet` + `.ply` and `<previews_dir>/<scene>.png` for this rank's
    scenes; returns the Parquet files written. Files of scenes absent from `views_dir` are
    kept, and counted, unless `prune`."""
    check(params, "export_gaussians params")
    shard = shard or Shard.from_env()
    out, previews_dir = Path(out), Path(previews_dir)
    distinct_outputs(out, previews_dir)
    stores = list(scene_paths(views_dir, ".zarr", "views store", only_scene).values())
    set_torch_threads(params.threads)
    torch_device = device_for_rank(device)
    model, model_hash = load_splat_model(Path(splat_dir), torch_device)
    fusion = {k: v for k, v in (("rel", params.fusion_rel_threshold),
                                ("abs", params.fusion_abs_threshold)) if v is not None}
    with_fusion_thresholds(model, params.fusion_rel_threshold, params.fusion_abs_threshold)
    timer = StageTimer(f"export-gaussians[{shard.rank}/{shard.world}]", "scenes")
    mine = stores[shard.rank :: shard.world]
    written, previews, done, total = [], 0, 0, 0
    with output_root(out), output_root(previews_dir):
        if shard.rank == 0 and only_scene is None:
            keep = {s.stem for s in stores}
            prune_stale([out, previews_dir], keep, OUTPUT_SUFFIXES, "exports", prune)
        for path in track(mine, "exporting Gaussians"):
            scene = path.stem
            views = read_views(path, context_only=True)
            check_views(path, views)
            views = views.context_views(first_view(params, scene, len(views.context)))
            expected = fingerprint(  # the fusion overrides only when set: old exports stay done
                VERSION, model_hash, views.frame_ids, views.rgb, views.K, views.c2w,
                *([fusion] if fusion else []),
            )
            expected_preview = fingerprint(expected, fingerprint_values(params))
            target, ply = out / f"{scene}.parquet", out / f"{scene}.ply"
            preview = previews_dir / f"{scene}.png"
            table_done = is_done(target, expected) and is_done(ply, expected)
            if table_done and is_done(preview, expected_preview):
                done += 1
                continue
            rgb, K, c2w = view_tensors(views, torch_device)
            with torch.no_grad():
                gaussians, _ = model(rgb, K, c2w)
                shown = torch.from_numpy(context_indices(len(rgb), params.preview_views, 0))
                rendered = render(gaussians, c2w[shown], K[shown], tuple(rgb.shape[-2:]))
            image = preview_image(views.rgb[shown.numpy()], rendered, params.preview_scale)
            writers = [(preview, partial(write_preview, image=image, fingerprint=expected_preview))]
            if not table_done:
                table, sh_rest = table_gaussians(gaussians)
                extra = {"fingerprint": expected}
                writers = [
                    (ply, partial(write_ply, gaussians=table, sh_rest=sh_rest, stamp=expected)),
                    *writers,
                    (target, partial(write_parquet, gaussians=table, scene_id=scene,
                                     model_hash=model_hash, extra=extra)),
                ]  # fmt: skip
            write_together(writers)
            if not table_done:
                written.append(target)
                total += len(table)
            previews += 1
    timer.summary(
        len(mine),
        f"{len(written)} exported ({total} Gaussians), {previews} previews, {done} already done",
    )
    return written
