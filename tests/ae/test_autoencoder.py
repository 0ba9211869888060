"""The autoencoder model, its checkpoint API, and the token loader over zarr stores."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
import zarr

import pipeline.autoencoder
import pipeline.autoencoder.batches as token_loader
from pipeline.artifacts.splits import read_split
from pipeline.artifacts.tokens import create_tokens, open_token_stores
from pipeline.autoencoder.batches import TokenLoader
from pipeline.autoencoder.model import (
    Autoencoder,
    AutoencoderConfig,
    decode_codes,
    load_autoencoder,
    reconstruction_loss,
    save_autoencoder,
)
from pipeline.core.errors import InputError

SMALL = AutoencoderConfig(in_dim=16, encoder_dims=(32, 16, 8), decoder_dims=(16, 32))
ATTRS = {"model": "synthetic", "revision": None, "vision_feature_layer": -1, "grid": [3, 3]}


def write_store(path: Path, tokens: np.ndarray, attrs: dict | None = None) -> Path:
    """A token store of `tokens` [F, T, D] through the extract-tokens writer."""
    n, t, d = tokens.shape
    array = create_tokens(path, n, t, d, np.arange(n) * 10, attrs or ATTRS, "zstd", 1)
    array[...] = tokens.astype(np.float16)
    return path


def indexed_store(path: Path, scene: int, frames: int) -> Path:
    """Token (scene, f, t) holds the value scene*1000 + f*10 + t in every channel."""
    values = scene * 1000 + np.arange(frames)[:, None] * 10 + np.arange(9)[None, :]
    return write_store(path, np.repeat(values[..., None], 4, axis=2).astype(np.float16))


def test_codes_lie_on_the_unit_sphere():
    model = Autoencoder(SMALL).eval()
    codes = model.encode(torch.randn(50, 16) * 30)
    assert codes.shape == (50, 8)
    torch.testing.assert_close(codes.norm(dim=-1), torch.ones(50))


def test_paper_layers_and_released_key_layout():
    """Encoder D->2048 then (BN, GELU, Linear) x3; decoder keys decoder.0/.2/.4/.6."""
    model = Autoencoder(AutoencoderConfig())
    shapes = {k: tuple(v.shape) for k, v in model.state_dict().items() if k.endswith("weight")}
    assert shapes == {
        "encoder.0.weight": (2048, 3584),
        "encoder.1.weight": (2048,),
        "encoder.3.weight": (1024, 2048),
        "encoder.4.weight": (1024,),
        "encoder.6.weight": (512, 1024),
        "encoder.7.weight": (512,),
        "encoder.9.weight": (256, 512),
        "decoder.0.weight": (512, 256),
        "decoder.2.weight": (1024, 512),
        "decoder.4.weight": (2048, 1024),
        "decoder.6.weight": (3584, 2048),
    }
    assert model.config.code_dim == 256


def test_loss_takes_the_cosine_per_token():
    target = torch.randn(6, 16)
    scaled = target * torch.linspace(0.5, 2, 6)[:, None]  # every token parallel to its target
    torch.testing.assert_close(
        reconstruction_loss(scaled, target), torch.nn.functional.mse_loss(scaled, target)
    )
    flipped = -target
    expected = torch.nn.functional.mse_loss(flipped, target) + 2.0
    torch.testing.assert_close(reconstruction_loss(flipped, target), expected)


def test_checkpoint_round_trip(tmp_path: Path):
    torch.manual_seed(0)
    model = Autoencoder(SMALL, {"model": "m", "revision": "r", "vision_feature_layer": -1})
    model.train()
    model(torch.randn(64, 16) * 3)  # moves the BatchNorm running stats off their defaults
    save_autoencoder(model, tmp_path / "ae")
    loaded = load_autoencoder(tmp_path / "ae")
    assert not loaded.training and loaded.config == SMALL
    assert loaded.token_source == model.token_source
    for key, value in model.state_dict().items():
        torch.testing.assert_close(loaded.state_dict()[key], value, rtol=0, atol=0)
    tokens = torch.randn(10, 16)
    model.eval()
    torch.testing.assert_close(loaded.encode(tokens), model.encode(tokens), rtol=0, atol=0)
    torch.testing.assert_close(loaded.decode(loaded.encode(tokens)), model(tokens)[1])
    assert json.loads((tmp_path / "ae" / "config.json").read_text())["config"]["in_dim"] == 16
    assert sorted(p.name for p in (tmp_path / "ae").iterdir()) == [
        "config.json",
        "model.safetensors",
    ]


def test_decode_codes_is_the_model_decode_on_raw_codes(tmp_path: Path):
    torch.manual_seed(1)
    model = Autoencoder(SMALL)
    save_autoencoder(model, tmp_path / "ae")
    codes = np.random.default_rng(0).normal(size=(12, 8)).astype(np.float32)  # not unit norm
    decoded = decode_codes(tmp_path / "ae", codes)
    with torch.no_grad():
        expected = model.eval().decode(torch.from_numpy(codes)).numpy()
    assert decoded.dtype == np.float32 and decoded.shape == (12, 16)
    np.testing.assert_array_equal(decoded, expected)
    assert decode_codes is pipeline.autoencoder.decode_codes
    with pytest.raises(InputError, match=r"codes are \[12, 4\], it decodes \[N, 8\]"):
        decode_codes(tmp_path / "ae", codes[:, :4])


def test_checkpoint_that_does_not_match_its_config_is_one_line(tmp_path: Path):
    save_autoencoder(Autoencoder(SMALL), tmp_path / "ae")
    config = json.loads((tmp_path / "ae" / "config.json").read_text())
    config["config"]["encoder_dims"] = [32, 16, 4]
    (tmp_path / "ae" / "config.json").write_text(json.dumps(config))
    with pytest.raises(InputError, match="weights do not match") as err:
        load_autoencoder(tmp_path / "ae")
    assert "\n" not in str(err.value)
    with pytest.raises(InputError, match="run train-ae first"):
        load_autoencoder(tmp_path / "nothing")


def test_loader_yields_every_token_once_in_a_seeded_random_order(tmp_path: Path):
    indexed_store(tmp_path / "t" / "a.zarr", 1, 6)
    stores = open_token_stores(indexed_store(tmp_path / "t" / "b.zarr", 2, 5).parent)
    pairs = [(s, f) for s, store in enumerate(stores) for f in range(store.tokens.shape[0])]
    loader = TokenLoader(
        stores, np.array(pairs), 7, shuffle=True, equal_shards=True, seed=3, buffer_frames=2
    )
    epoch0 = [b[:, 0].float().numpy() for b in loader.batches(0)]
    assert {len(b) for b in epoch0[:-1]} == {7} and loader.tokens_per_epoch() == 99
    values = np.concatenate(epoch0)
    expected = [
        s * 1000 + f * 10 + t for s, n in ((1, 6), (2, 5)) for f in range(n) for t in range(9)
    ]
    assert sorted(values.tolist()) == sorted(float(np.float16(v)) for v in expected)
    assert not np.array_equal(values, np.sort(values))
    again = np.concatenate([b[:, 0].float().numpy() for b in loader.batches(0)])
    other = np.concatenate([b[:, 0].float().numpy() for b in loader.batches(1)])
    assert np.array_equal(values, again) and not np.array_equal(values, other)


def test_ranks_get_disjoint_equal_shards(tmp_path: Path):
    stores = open_token_stores(indexed_store(tmp_path / "t" / "a.zarr", 0, 7).parent)
    pairs = np.array([(0, f) for f in range(7)])
    shards = [
        TokenLoader(stores, pairs, 4, shuffle=True, equal_shards=True, rank=r, world_size=2)
        for r in range(2)
    ]
    frames = [set(s.epoch_pairs(0)[:, 1].tolist()) for s in shards]
    assert len(frames[0]) == len(frames[1]) == 3 and not frames[0] & frames[1]
    counts = [sum(1 for _ in s.batches(0)) for s in shards]
    assert counts[0] == counts[1]


def test_loader_reads_a_few_frames_ahead_only(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    stores = open_token_stores(indexed_store(tmp_path / "t" / "a.zarr", 0, 40).parent)
    reads = []
    original = token_loader.read_frames
    monkeypatch.setattr(
        token_loader, "read_frames", lambda store, f: reads.append(f) or original(store, f)
    )
    loader = TokenLoader(
        stores, np.array([(0, f) for f in range(40)]), 9, shuffle=True, equal_shards=False,
        buffer_frames=4, workers=2,
    )  # fmt: skip
    batches = loader.batches(0)
    next(batches)
    assert len(reads) <= 4 + 2 + 2  # one buffer, the look-ahead, threads already started
    assert sum(len(b) for b in batches) + 9 == 40 * 9


def test_bad_token_stores_are_one_line_errors(tmp_path: Path):
    good = write_store(tmp_path / "tokens" / "a.zarr", np.ones((2, 9, 16)))
    write_store(tmp_path / "tokens" / "b.zarr", np.ones((2, 9, 8)))
    cases = {"D=8": lambda: open_token_stores(tmp_path / "tokens")}
    other = dict(ATTRS, model="another")
    write_store(tmp_path / "source" / "a.zarr", np.ones((2, 9, 16)))
    write_store(tmp_path / "source" / "b.zarr", np.ones((2, 9, 16)), other)
    cases["tokens from"] = lambda: open_token_stores(tmp_path / "source")
    write_store(tmp_path / "grid" / "a.zarr", np.ones((2, 9, 16)), dict(ATTRS, grid=[2, 2]))
    cases["grid"] = lambda: open_token_stores(tmp_path / "grid")
    ids = write_store(tmp_path / "ids" / "a.zarr", np.ones((2, 9, 16)))
    zarr.open_group(ids, mode="r+").__delitem__("frame_ids")
    cases["lacks the array 'frame_ids'"] = lambda: open_token_stores(tmp_path / "ids")
    garbled = write_store(tmp_path / "garbled" / "a.zarr", np.ones((2, 9, 16)))
    (garbled / "zarr.json").write_text("{not json")
    cases["zarr.json: not valid zarr metadata"] = lambda: open_token_stores(tmp_path / "garbled")
    shard = good / "tokens" / "c" / "1" / "0" / "0"
    data = bytearray(shard.read_bytes())
    data[5] ^= 0xFF
    shard.write_bytes(bytes(data))
    stores = open_token_stores(tmp_path / "tokens", ["a"])
    cases["array 'tokens' shard c/1/0/0 inner chunk 0 fails its CRC32C checksum"] = lambda: (
        token_loader.read_frames(stores[0], 1)
    )
    cut = write_store(tmp_path / "cut" / "a.zarr", np.ones((2, 9, 16))) / "tokens" / "c" / "1"
    (cut / "0" / "0").write_bytes(data[:5])
    cases["array 'tokens' shard c/1/0/0 index fails"] = lambda: open_token_stores(cut.parents[3])
    split = tmp_path / "split.txt"
    split.write_text("a\nmissing_scene\n")
    cases["lack a token store"] = lambda: open_token_stores(
        tmp_path / "tokens", read_split(split), split
    )
    for message, call in cases.items():
        with pytest.raises(InputError, match=message) as err:
            call()
        assert "\n" not in str(err.value), message


def test_split_file_skips_blanks_and_comments(tmp_path: Path):
    split = tmp_path / "scannetv2_train.txt"
    split.write_text("scene0000_00\n\n# comment\nscene0001_00  # trailing\n")
    assert read_split(split) == ["scene0000_00", "scene0001_00"]
    split.write_text("\n")
    with pytest.raises(InputError, match="lists no scenes"):
        read_split(split)
