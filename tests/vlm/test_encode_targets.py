"""encode-targets: every pool frame through the VLM and the autoencoder's encoder in one
pass, no raw token written, and the codes of the token sample equal to encoding its tokens."""

from __future__ import annotations

import dataclasses
import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

from pipeline.artifacts.tokens import open_tokens
from pipeline.autoencoder.model import (
    Autoencoder,
    AutoencoderConfig,
    load_autoencoder,
    save_autoencoder,
)
from pipeline.core.errors import InputError
from pipeline.stages import encode_targets, extract_tokens
from pipeline.vlm.extraction import ExtractTokensParams

CONFIG = AutoencoderConfig(in_dim=64, encoder_dims=(32, 16), decoder_dims=(32,))
PARAMS = encode_targets.EncodeTargetsParams(batch_frames=2)


def autoencoder(root: Path, model: str, config: AutoencoderConfig = CONFIG, **source) -> Path:
    """A randomly initialised autoencoder saved as train-ae would, trained on `model`."""
    torch.manual_seed(0)
    token_source = {"model": model, "revision": None, "vision_feature_layer": -1, **source}
    save_autoencoder(Autoencoder(config, token_source).eval(), root)
    return root


def encode(tiny: Path, views: Path, ae: Path, out: Path, **kwargs) -> list[Path]:
    scans = views.parent / "scans.json"
    return encode_targets.run(PARAMS, views, scans, str(tiny), None, "auto", ae, out,
                              device="cpu", **kwargs)  # fmt: skip


def digest(root: Path) -> dict[str, str]:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}  # fmt: skip


def test_codes_of_every_frame_equal_encoding_the_sampled_tokens(
    tiny_dir: Path, views_dir: Path, tmp_path: Path
):
    ae = autoencoder(tmp_path / "ae", str(tiny_dir))
    written = encode(tiny_dir, views_dir, ae, tmp_path / "targets")
    assert [p.name for p in written] == ["scene0000_00.zarr", "scene0001_00.zarr"]
    group = zarr.open_group(tmp_path / "targets" / "scene0000_00.zarr", mode="r")
    assert sorted(name for name, _ in group.arrays()) == ["codes", "frame_ids"]  # no tokens
    codes, ids = group["codes"][...], group["frame_ids"][...]
    views = zarr.open_group(views_dir / "scene0000_00.zarr", mode="r")
    assert ids.tolist() == views["frame_ids"][...].tolist()  # every pool frame
    assert codes.dtype == np.float16 and codes.shape == (5, 27, 27, 16)
    np.testing.assert_allclose(np.linalg.norm(codes.astype(np.float32), axis=-1), 1, atol=2e-3)
    # the token sample's frames: encode(stored float16 tokens) is what the one pass wrote
    sample = dataclasses.replace(ExtractTokensParams(model=str(tiny_dir)), frames=2)
    extract_tokens.run(sample, views_dir, views_dir.parent / "scans.json", tmp_path / "tokens",
                       device="cpu")  # fmt: skip
    store = open_tokens(tmp_path / "tokens" / "scene0000_00.zarr")
    rows = [ids.tolist().index(i) for i in store.frame_ids]
    with torch.no_grad():
        tokens = torch.from_numpy(store.tokens[...]).float().reshape(-1, 64)
        expected = load_autoencoder(ae).encode(tokens)
    np.testing.assert_allclose(
        codes[rows].reshape(-1, 16).astype(np.float32), expected.numpy(), atol=1e-3
    )
    before = digest(tmp_path / "targets")
    assert encode(tiny_dir, views_dir, ae, tmp_path / "targets") == []  # resumed: nothing to do
    assert digest(tmp_path / "targets") == before
    assert not [p for p in (tmp_path / "targets").iterdir() if p.name.startswith(".")]


def test_scenes_whose_views_are_gone_are_kept_unless_pruned(
    tiny_dir: Path, views_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture
):
    ae = autoencoder(tmp_path / "ae", str(tiny_dir))
    out = tmp_path / "targets"
    encode(tiny_dir, views_dir, ae, out)
    finished = digest(out)
    shutil.rmtree(views_dir / "scene0001_00.zarr")
    capsys.readouterr()
    assert encode(tiny_dir, views_dir, ae, out) == []
    line = "kept the targets of 1 scene(s) absent from the inputs (--prune removes them)"
    assert line in capsys.readouterr().err
    assert digest(out) == finished  # nothing deleted, nothing rewritten
    assert encode(tiny_dir, views_dir, ae, out, prune=True) == []
    assert "removed the targets of 1 scene(s) absent from the inputs" in capsys.readouterr().err
    assert [p.name for p in out.iterdir()] == ["scene0000_00.zarr"]


@pytest.mark.parametrize(
    ("config", "source", "problem"),
    [
        (AutoencoderConfig(in_dim=32, encoder_dims=(16,), decoder_dims=()), {},
         "the VLM gives D=64, the autoencoder expects D=32"),
        (CONFIG, {"vision_feature_layer": -2}, "but the autoencoder was trained on tokens of"),
    ],
)  # fmt: skip
def test_an_autoencoder_of_other_tokens_is_refused(
    tiny_dir: Path, views_dir: Path, tmp_path: Path, config, source, problem
):
    ae = autoencoder(tmp_path / "ae", str(tiny_dir), config, **source)
    out = tmp_path / "targets"
    with pytest.raises(InputError, match=problem) as err:
        encode(tiny_dir, views_dir, ae, out)
    assert "\n" not in str(err.value) and not (out.exists() and any(out.iterdir()))
