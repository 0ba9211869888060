"""The export-gaussians stage on a tiny random model: the file contract, resume, previews."""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from freesplat.wall import tiny_params, write_scene
from PIL import Image
from plyfile import PlyData
from typer.testing import CliRunner

from pipeline.artifacts.gaussians import SH_C0, ply_properties, read_metadata
from pipeline.artifacts.views import read_views
from pipeline.cli import app
from pipeline.core.distributed import Shard
from pipeline.core.errors import InputError
from pipeline.freesplat.model import FreeSplat, save_model
from pipeline.freesplat.previews import HEADER, labelled
from pipeline.freesplat.render import sh_basis
from pipeline.stages import export_gaussians
from pipeline.stages.export_gaussians import ExportGaussiansParams, view_tensors, world_sh

CODE_DIM = 8
SCENES = ("wall0000_00", "wall0001_00")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> tuple[Path, Path]:
    """Two wall scenes' views and a tiny randomly initialised model saved by `save_model`."""
    root = tmp_path_factory.mktemp("inputs")
    for name in SCENES:
        write_scene(root, name, frames=4, code_dim=CODE_DIM)
    torch.manual_seed(0)
    cfg = dataclasses.replace(tiny_params().model, code_dim=CODE_DIM)
    save_model(FreeSplat(cfg).eval(), root / "splat")
    return root / "views", root / "splat"


def export(tmp: Path, inputs: tuple[Path, Path], **kwargs) -> list[Path]:
    views, splat = inputs
    params = kwargs.pop("params", ExportGaussiansParams(preview_views=2, preview_scale=3))
    return export_gaussians.run(
        params, views, splat, tmp / "gaussians", tmp / "previews", device="cpu", **kwargs
    )


def model_output(inputs: tuple[Path, Path], scene: str):
    views, splat = inputs
    cpu = torch.device("cpu")
    model, _ = export_gaussians.load_splat_model(splat, cpu)
    with torch.no_grad():
        gaussians, _ = model(*view_tensors(read_views(views / f"{scene}.zarr"), cpu))
    return gaussians


@pytest.fixture(scope="module")
def exported(tmp_path_factory, inputs) -> Path:
    out = tmp_path_factory.mktemp("export")
    assert len(export(out, inputs)) == len(SCENES)
    return out


def test_parquet_holds_the_model_output_exactly(exported, inputs):
    scene = SCENES[0]
    path = exported / "gaussians" / f"{scene}.parquet"
    frame = pd.read_parquet(path)
    g = model_output(inputs, scene)
    assert len(frame) == len(g.means) > 0
    columns = {"x y z": g.means, "qw qx qy qz": g.quats, "sx sy sz": g.scales}
    for names, expected in columns.items():
        np.testing.assert_array_equal(frame[names.split()].to_numpy(), expected.numpy())
    np.testing.assert_array_equal(frame["opacity"].to_numpy(), g.opacities.numpy())
    colors = (SH_C0 * g.sh[:, 0] + 0.5).clamp(0, 1).numpy()
    np.testing.assert_array_equal(frame[["r", "g", "b"]].to_numpy(), colors)
    np.testing.assert_array_equal(np.stack(frame["code"].to_numpy()), g.codes.numpy())
    weights = hashlib.sha256((inputs[1] / "model.safetensors").read_bytes()).hexdigest()
    metadata = read_metadata(path)
    assert metadata["scene_id"] == scene and metadata["code_dim"] == str(CODE_DIM)
    assert metadata["model"] == weights and len(metadata["fingerprint"]) == 64


def test_ply_has_the_standard_properties(exported, inputs):
    ply = PlyData.read(str(exported / "gaussians" / f"{SCENES[0]}.ply"))
    vertex = ply["vertex"]
    g = model_output(inputs, SCENES[0])
    n_rest = g.sh.shape[1] - 1  # degree 2: 8 coefficients a channel
    assert [p.name for p in vertex.properties] == ply_properties(n_rest)
    assert vertex.count == len(g.means)
    np.testing.assert_array_equal(vertex["x"], g.means[:, 0].numpy())
    np.testing.assert_allclose(vertex["f_dc_0"], g.sh[:, 0, 0].numpy(), atol=1e-5)


def test_previews_have_the_expected_size(exported):
    for scene in SCENES:
        with Image.open(exported / "previews" / f"{scene}.png") as image:
            # the label band, then 2 views a row each, 4 panels of 32 x 32 upscaled 3 times
            assert image.size == (4 * 32 * 3, HEADER + 2 * 32 * 3)
            assert image.mode == "RGB"


def test_previews_label_their_columns_the_same_way_every_time():
    image = np.zeros((64, 4 * 96, 3), np.uint8)
    first, again = labelled(image), labelled(image)
    assert first.shape == (HEADER + 64, 4 * 96, 3) and np.array_equal(first, again)
    band = first[:HEADER].reshape(HEADER, 4, 96, 3)
    assert all(band[:, i].max() == 255 for i in range(4))  # white text over each column
    assert not first[HEADER:].any()


def test_a_rerun_skips_and_a_preview_change_redraws_only_previews(tmp_path, exported, inputs):
    shutil.copytree(exported, tmp_path, dirs_exist_ok=True)
    files = sorted((tmp_path / "gaussians").iterdir()) + sorted((tmp_path / "previews").iterdir())
    stamps = {p: p.stat().st_mtime_ns for p in files}
    assert export(tmp_path, inputs) == []
    assert {p: p.stat().st_mtime_ns for p in files} == stamps
    assert export(tmp_path, inputs, params=ExportGaussiansParams(2, 1)) == []
    for path, stamp in stamps.items():
        assert (path.stat().st_mtime_ns == stamp) == (path.suffix != ".png"), path
    with Image.open(tmp_path / "previews" / f"{SCENES[0]}.png") as image:
        assert image.size == (4 * 32, HEADER + 2 * 32)


def test_shards_and_stale_scenes(tmp_path, inputs):
    views, splat = inputs
    written = export(tmp_path, inputs, shard=Shard(1, 2))
    assert [p.name for p in written] == [f"{SCENES[1]}.parquet"]
    fewer = tmp_path / "views"
    shutil.copytree(views / f"{SCENES[0]}.zarr", fewer / f"{SCENES[0]}.zarr")
    export(tmp_path, (fewer, splat))  # without prune, the other scene's files are kept
    assert len(list((tmp_path / "gaussians").iterdir())) == 4
    export(tmp_path, (fewer, splat), prune=True)
    assert sorted(p.name for p in (tmp_path / "gaussians").iterdir()) == [
        f"{SCENES[0]}.parquet",
        f"{SCENES[0]}.ply",
    ]
    assert [p.name for p in (tmp_path / "previews").iterdir()] == [f"{SCENES[0]}.png"]


def test_world_sh_evaluates_like_the_rotated_frame():
    gen = torch.Generator().manual_seed(0)
    n, degree = 50, 2
    sh = torch.randn(n, (degree + 1) ** 2, 3, generator=gen)
    frame = torch.linalg.qr(torch.randn(n, 3, 3, generator=gen)).Q
    dirs = torch.nn.functional.normalize(torch.randn(n, 3, generator=gen), dim=-1)
    local = (dirs[:, None, :] @ frame).squeeze(1)  # as render.sh_colors
    expected = (sh_basis(local, degree)[:, :, None] * sh).sum(1)
    got = (sh_basis(dirs, degree)[:, :, None] * world_sh(sh, frame)).sum(1)
    torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_bad_input_is_one_line(tmp_path, inputs):
    views, _ = inputs
    with pytest.raises(InputError, match="no trained splat model"):
        export(tmp_path, (views, tmp_path / "nowhere"))
    renamed = tmp_path / "renamed"
    shutil.copytree(views / f"{SCENES[0]}.zarr", renamed / "other0000_00.zarr")
    with pytest.raises(InputError, match="scene_id attribute is 'wall0000_00'"):
        export(tmp_path, (renamed, inputs[1]))
    result = CliRunner().invoke(
        app, ["export-gaussians", "--views", str(views), "--splat", str(tmp_path / "nowhere")]
    )
    assert result.exit_code == 2
    assert result.output.strip().count("\n") == 0 and "no trained splat model" in result.output


def test_fusion_thresholds_at_export_fuse_more_or_nothing(tmp_path, exported, inputs):
    """Thresholds of 0 fuse nothing (one Gaussian per context pixel, by PTF's strict test);
    huge ones fuse every pixel that sees an earlier Gaussian; either reruns the export, whose
    default (the model's own) files stay done."""
    views = read_views(inputs[0] / f"{SCENES[0]}.zarr").context_views()
    pixels = int(np.prod(views.rgb.shape[:3]))  # [V, H, W, 3]

    def rows(rel: float | None, absolute: float | None, where: Path) -> tuple[int, int]:
        """(Gaussians of the first scene, scenes exported) at these thresholds."""
        shutil.copytree(exported, where, dirs_exist_ok=True)
        params = ExportGaussiansParams(2, 3, fusion_rel_threshold=rel,
                                       fusion_abs_threshold=absolute)
        written = export(where, inputs, params=params)
        return len(pd.read_parquet(where / "gaussians" / f"{SCENES[0]}.parquet")), len(written)

    trained = len(pd.read_parquet(exported / "gaussians" / f"{SCENES[0]}.parquet"))
    assert rows(None, None, tmp_path / "same") == (trained, 0)
    assert rows(0.0, 0.0, tmp_path / "none") == (pixels, len(SCENES))
    fused, rerun = rows(1e3, 1e3, tmp_path / "all")
    assert rerun == len(SCENES) and fused <= trained < pixels
