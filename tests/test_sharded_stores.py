"""The sharded per-frame arrays of the views, token and targets stores: a few files a scene,
each shard written whole once, and every fault of a shard file a one-line error naming the
store, the array and the shard (and inner chunk)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr
from zarr.storage import LocalStore

from pipeline.artifacts.tokens import create_tokens, open_tokens, read_frames
from pipeline.artifacts.views import Views, open_views, read_views, write_views
from pipeline.artifacts.zarr_groups import (
    MAX_SHARDS,
    create_array,
    create_frames,
    open_store,
    read,
    shard_frames,
)
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import damage, is_done, stamp_store
from pipeline.core.integrity import shard_index

BIG = 5000  # frames of a large ScanNet scene


def views_of(frames: int, size: int = 2) -> Views:
    rng = np.random.default_rng(0)
    return Views(
        scene_id="scene0000_00",
        frame_ids=np.arange(frames, dtype=np.int64) * 10,
        c2w=np.repeat(np.eye(4)[None], frames, 0),
        K=np.repeat(np.eye(3)[None], frames, 0),
        rgb=rng.integers(0, 256, (frames, size, size, 3), dtype=np.uint8),
        source_size=(8, 6),
        crop=(0.0, 0.0, 1.0, 1.0),
        depth=rng.uniform(0.5, 4, (frames, size, size)).astype(np.float32),
        context=np.arange(0, frames, 3, dtype=np.int64),
    )


def token_store(path: Path, frames: int, dim: int = 2, batch: int = 16) -> np.ndarray:
    """A stamped token store of `frames` frames of 9 tokens, written `batch` frames at a time."""
    tokens = np.random.default_rng(1).standard_normal((frames, 9, dim)).astype(np.float16)
    writer = create_tokens(path, frames, 9, dim, np.arange(frames), {"grid": [3, 3]}, "zstd", 1,
                           batch)  # fmt: skip
    for start in range(0, frames, batch):
        writer[start : start + batch] = tokens[start : start + batch]
    stamp_store(path, "stamp")
    return tokens


def targets_store(path: Path, frames: int, batch: int = 16) -> np.ndarray:
    """A stamped targets store (codes [F, 3, 3, 2], frame_ids), as encode-targets writes it."""
    codes = np.random.default_rng(2).standard_normal((frames, 3, 3, 2)).astype(np.float16)
    group = zarr.open_group(path, mode="w", zarr_format=3)
    writer = create_frames(group, "codes", codes.shape, "float16", batch)
    for start in range(0, frames, batch):
        writer[start : start + batch] = codes[start : start + batch]
    create_array(group, "frame_ids", (frames,), "int64")[...] = np.arange(frames)
    stamp_store(path, "stamp")
    return codes


def files(path: Path) -> int:
    return sum(1 for p in path.rglob("*") if p.is_file())


def flip(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0xFF
    path.write_bytes(bytes(data))


def test_shards_are_a_multiple_of_the_batch_and_at_most_sixteen():
    assert shard_frames(BIG, 16) == 320 and -(-BIG // 320) == MAX_SHARDS
    assert shard_frames(BIG) == 313 and shard_frames(10, 4) == 4 and shard_frames(0) == 1
    for frames in (1, 15, 16, 17, 600, 4999, BIG):
        for batch in (1, 2, 7, 16):
            size = shard_frames(frames, batch)
            assert size % batch == 0 and -(-frames // size) <= MAX_SHARDS


def test_a_five_thousand_frame_scene_is_at_most_twenty_files_a_store(tmp_path):
    write_views(tmp_path / "views.zarr", views_of(BIG), {})
    stamp_store(tmp_path / "views.zarr", "stamp")
    token_store(tmp_path / "tokens.zarr", BIG)
    targets_store(tmp_path / "targets.zarr", BIG)
    counts = {name: files(tmp_path / f"{name}.zarr") for name in ("views", "tokens", "targets")}
    assert counts == {"views": 13, "tokens": 20, "targets": 20}
    for name in counts:
        assert damage(tmp_path / f"{name}.zarr") is None


def test_values_round_trip(tmp_path):
    views = views_of(37)
    write_views(tmp_path / "v.zarr", views, {})
    back = read_views(tmp_path / "v.zarr")
    for name in ("frame_ids", "c2w", "K", "rgb", "depth", "context"):
        np.testing.assert_array_equal(getattr(back, name), getattr(views, name))
    context = read_views(tmp_path / "v.zarr", context_only=True)
    rows = views.context
    np.testing.assert_array_equal(context.rgb, views.rgb[rows])
    np.testing.assert_array_equal(context.depth, views.depth[rows])
    np.testing.assert_array_equal(context.frame_ids, views.frame_ids[rows])
    np.testing.assert_array_equal(context.context, np.arange(len(rows)))
    tokens = token_store(tmp_path / "t.zarr", 37, batch=4)
    store = open_tokens(tmp_path / "t.zarr")
    assert store.tokens.shards == (4, 9, 2) and store.tokens.chunks == (1, 9, 2)
    np.testing.assert_array_equal(read_frames(store, slice(0, 37)), tokens)
    np.testing.assert_array_equal(read_frames(store, 35), tokens[35])


def test_each_shard_is_written_once_and_whole(tmp_path, monkeypatch):
    written: list[str] = []
    store_set = LocalStore.set

    async def record(self, key, value, *args, **kwargs):
        written.append(key)
        return await store_set(self, key, value, *args, **kwargs)

    monkeypatch.setattr(LocalStore, "set", record)
    codes = targets_store(tmp_path / "c.zarr", 50, batch=3)  # shards of 6 rows, 2 writes each
    shards = sorted(key for key in written if key.startswith("codes/c/"))
    assert shards == [f"codes/c/{i}/0/0/0" for i in range(9)]  # each written once
    _, arrays = open_store(tmp_path / "c.zarr", "targets store", ("codes",))
    assert arrays["codes"].shards[0] == 6
    np.testing.assert_array_equal(read(arrays["codes"]), codes)
    group = zarr.open_group(tmp_path / "o.zarr", mode="w", zarr_format=3)
    writer = create_frames(group, "x", (5, 2), "int64")
    with pytest.raises(ValueError, match="in order"):
        writer[1:3] = np.zeros((2, 2))


def test_a_flipped_byte_in_an_inner_chunk_is_not_done_and_a_one_line_error(tmp_path):
    path = tmp_path / "t.zarr"
    token_store(path, 40)  # shards of 16 frames
    assert is_done(path, "stamp")
    shard = path / "tokens" / "c" / "1" / "0" / "0"
    flip(shard, int(shard_index(shard, 16)[3, 0]) + 5)  # inside inner chunk 3
    where = "array 'tokens' shard c/1/0/0 inner chunk 3"
    assert not is_done(path, "stamp")
    assert damage(path) == f"{where} fails its CRC32C checksum (damaged)"
    store = open_tokens(path)  # opening reads the shard indexes, not the chunks
    read_frames(store, slice(0, 16))
    with pytest.raises(InputError) as err:
        read_frames(store, slice(16, 32))
    assert str(err.value) == f"{path}: {where} fails its CRC32C checksum (damaged)"


@pytest.mark.parametrize(
    ("fault", "problem"),
    [
        ("deleted", "shard c/0/0/0/0 is missing (deleted or never written)"),
        ("truncated", "shard c/0/0/0/0 index fails its CRC32C checksum (damaged)"),
        ("index", "shard c/0/0/0/0 index fails its CRC32C checksum (damaged)"),
    ],
)
def test_a_damaged_shard_file_is_a_one_line_error_on_open(tmp_path, fault, problem):
    path = tmp_path / "scene0000_00.zarr"
    write_views(path, views_of(20), {})
    stamp_store(path, "stamp")
    shard = path / "rgb" / "c" / "0" / "0" / "0" / "0"
    if fault == "deleted":
        shard.unlink()
    elif fault == "truncated":
        shard.write_bytes(shard.read_bytes()[:-100])
    else:
        flip(shard, shard.stat().st_size - 20)  # an offset in the index (20 x 16 bytes + CRC)
    with pytest.raises(InputError) as err:
        open_views(path)
    assert str(err.value) == f"{path}: damaged views store: array 'rgb' {problem}"
    assert not is_done(path, "stamp")


def test_an_inner_chunk_the_index_marks_empty_is_missing(tmp_path):
    import google_crc32c

    path = tmp_path / "c.zarr"
    targets_store(path, 20, batch=2)  # shards of 2 frames
    shard = path / "codes" / "c" / "3" / "0" / "0" / "0"
    data = bytearray(shard.read_bytes())
    index = np.frombuffer(bytes(data[-36:-4]), "<u8").copy().reshape(2, 2)
    index[1] = 2**64 - 1
    raw = index.astype("<u8").tobytes()
    data[-36:] = raw + google_crc32c.value(raw).to_bytes(4, "little")
    shard.write_bytes(bytes(data))
    with pytest.raises(InputError) as err:
        open_store(path, "targets store", ("codes",))
    assert str(err.value) == (
        f"{path}: damaged targets store: array 'codes' shard c/3/0/0/0 inner chunk 1 is marked "
        "empty in its shard's index (never written)"
    )
