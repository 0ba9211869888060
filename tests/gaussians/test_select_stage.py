"""The `select-tokens` stage: the `data/selected/<scene>.parquet` contract, resume, errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import torch

from pipeline.artifacts.gaussians import read_metadata, write_parquet
from pipeline.artifacts.tokens import create_tokens
from pipeline.autoencoder.model import Autoencoder, AutoencoderConfig, save_autoencoder
from pipeline.core.errors import InputError
from pipeline.stages.select_tokens import SelectTokensParams, run

CODE_DIM, DIM = 16, 24
PARAMS = SelectTokensParams(n_blocks=2, chunk=1000)
ATTRS = {"model": "synthetic", "revision": None, "vision_feature_layer": -1, "grid": [27, 27]}


@pytest.fixture
def inputs(tmp_path: Path, make_gaussians) -> Path:
    """Two scenes of Gaussians (3 and 2 whole blocks), their token stores, an autoencoder."""
    for i, n in enumerate((3 * 729 + 5, 2 * 729 + 1)):
        write_parquet(tmp_path / f"gaussians/s{i}.parquet", make_gaussians(n, CODE_DIM, i),
                      f"s{i}", "model-hash", extra={"fingerprint": f"export-{i}"})  # fmt: skip
        ids = np.arange(5, dtype=np.int64) * 10
        tokens = create_tokens(tmp_path / f"tokens/s{i}.zarr", 5, 729, DIM, ids, ATTRS, "none", 0)
        tokens[...] = np.zeros((5, 729, DIM), np.float16)
    torch.manual_seed(0)
    config = AutoencoderConfig(in_dim=DIM, encoder_dims=(32, CODE_DIM), decoder_dims=(32,))
    save_autoencoder(Autoencoder(config), tmp_path / "ae")
    return tmp_path


def select(root: Path, sampler: str, params: SelectTokensParams = PARAMS) -> list[Path]:
    dirs = (root / "gaussians", root / "tokens", root / "ae", root / f"selected-{sampler}")
    return run(params, sampler, *dirs, device="cpu")


@pytest.mark.parametrize("sampler", ["entropy", "fps", "random", "density", "frames"])
def test_writes_the_contract(inputs: Path, sampler: str):
    params = dataclasses.replace(PARAMS, n_blocks=3)  # s0 has 3 whole blocks, s1 only 2
    written = select(inputs, sampler, params)
    assert [p.name for p in written] == ["s0.parquet", "s1.parquet"]
    schema = pq.read_schema(written[0])
    assert schema.names == ["gaussian_id", "rank", "score"]
    assert [f.type for f in schema] == [pa.int64(), pa.int32(), pa.float32()]
    for path, blocks in zip(written, (3, 2 if sampler != "frames" else 3), strict=True):
        metadata = read_metadata(path)
        k = blocks * 729
        assert metadata["sampler"] == sampler and metadata["n_blocks"] == str(blocks)
        assert metadata["k"] == str(k) and metadata["scene_id"] == path.stem
        frame = pd.read_parquet(path)
        assert len(frame) == k and frame["gaussian_id"].is_unique
        assert np.array_equal(frame["rank"], np.arange(k))
    assert not [p for p in written[0].parent.iterdir() if p.name.startswith(".")]


def test_the_released_switches_reach_the_samplers(inputs: Path):
    random_frames = dataclasses.replace(PARAMS, frames_pick="random", seed=3)
    frames = pd.read_parquet(select(inputs, "frames", random_frames)[0])["gaussian_id"]
    picked = torch.randperm(5, generator=torch.Generator().manual_seed(3))[:2].tolist()
    assert frames.to_numpy()[::729].tolist() == [f * 729 for f in picked]
    in_draw_order = dataclasses.replace(PARAMS, density_order="draw")
    drawn = pd.read_parquet(select(inputs, "density", in_draw_order)[0])
    ours = pd.read_parquet(select(inputs, "density")[0])
    assert set(drawn["gaussian_id"]) == set(ours["gaussian_id"])  # the same draws
    assert np.all(np.diff(ours["score"]) <= 0) and not np.all(np.diff(drawn["score"]) <= 0)


def test_skips_a_finished_scene_and_redoes_a_changed_one(inputs: Path, make_gaussians):
    first = select(inputs, "fps")
    before = {p.name: p.read_bytes() for p in first}
    assert select(inputs, "fps") == []  # nothing to do
    write_parquet(inputs / "gaussians/s1.parquet", make_gaussians(2 * 729 + 1, CODE_DIM, 9),
                  "s1", "model-hash", extra={"fingerprint": "export-1b"})  # fmt: skip
    assert [p.name for p in select(inputs, "fps")] == ["s1.parquet"]
    assert (inputs / "selected-fps/s0.parquet").read_bytes() == before["s0.parquet"]
    changed = dataclasses.replace(PARAMS, order="spatial")
    assert len(select(inputs, "fps", changed)) == 2  # new params redo every scene


def test_same_inputs_give_the_same_bytes(inputs: Path):
    first = {p.name: p.read_bytes() for p in select(inputs, "density")}
    for path in (inputs / "selected-density").iterdir():
        path.unlink()
    assert {p.name: p.read_bytes() for p in select(inputs, "density")} == first


def test_fewer_than_729_gaussians_is_one_line(inputs: Path, make_gaussians):
    write_parquet(inputs / "gaussians/s2.parquet", make_gaussians(700, CODE_DIM), "s2", "m")
    with pytest.raises(InputError) as err:
        select(inputs, "random")
    assert "s2.parquet" in str(err.value) and "700" in str(err.value)
    assert "\n" not in str(err.value)


def test_bad_sampler_and_code_size_are_one_line(inputs: Path, make_gaussians):
    with pytest.raises(InputError, match="sampler must be one of"):
        select(inputs, "kmeans")
    write_parquet(inputs / "gaussians/s0.parquet", make_gaussians(800, 8), "s0", "m")
    with pytest.raises(InputError, match="C = 8, the autoencoder decodes 16"):
        select(inputs, "entropy")


def test_the_sampler_is_the_top_level_params_key(tmp_path: Path):
    from pipeline.artifacts.selected import read_sampler

    (tmp_path / "params.yaml").write_text("sampler: fps\nselect_tokens:\n  n_blocks: 2\n")
    assert read_sampler(tmp_path / "params.yaml") == "fps"
    (tmp_path / "other.yaml").write_text("select_tokens:\n  n_blocks: 2\n")
    assert read_sampler(tmp_path / "other.yaml") == "entropy"
    with pytest.raises(InputError, match="params file not found"):  # a typo is not a default
        read_sampler(tmp_path / "missing.yaml")


def test_cli_reads_the_top_level_sampler(inputs: Path):
    from typer.testing import CliRunner

    from pipeline.cli import app

    if "select-tokens" not in {c.name for c in app.registered_commands}:
        pytest.skip("select-tokens is not wired into pipeline/cli.py yet")
    params = inputs / "params.yaml"
    params.write_text("sampler: density\nselect_tokens:\n  n_blocks: 1\n")
    args = ["--gaussians", str(inputs / "gaussians"), "--tokens", str(inputs / "tokens"),
            "--ae", str(inputs / "ae"), "--out", str(inputs / "selected")]  # fmt: skip
    result = CliRunner().invoke(
        app, ["select-tokens", *args, "--params", str(params), "--device", "cpu"]
    )
    assert result.exit_code == 0, result.output
    assert read_metadata(inputs / "selected/s0.parquet")["sampler"] == "density"
    params.write_text("sampler: kmeans\nselect_tokens:\n  n_blocks: 1\n")
    result = CliRunner().invoke(app, ["select-tokens", *args, "--params", str(params)])
    assert result.exit_code == 2
    assert "sampler must be one of" in result.output and result.output.count("\n") == 1
