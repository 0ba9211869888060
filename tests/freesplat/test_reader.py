"""The on-demand reader of train-splat against a plain in-memory read of the same stores:
the same frames for every step's batch, bit for bit, and the same training losses; damage
in a chunk read mid-training is still a one-line error naming the store."""

from __future__ import annotations

import dataclasses
import threading
from pathlib import Path

import numpy as np
import pytest
import torch
from freesplat.wall import tiny_params, write_scene

from pipeline.artifacts.views import read_views
from pipeline.artifacts.zarr_groups import open_store, read
from pipeline.core.errors import InputError
from pipeline.freesplat.data import (
    Batch,
    Frames,
    crop_codes,
    open_scenes,
    prefetched,
    read_batch,
    sample_batch,
)
from pipeline.freesplat.losses import SplatLoss
from pipeline.freesplat.model import build_model
from pipeline.stages.train_splat import make_optimizer, step_loss

SCENES = {"wall0000_00": (7, np.array([1, 3, 4, 6])), "wall0001_00": (5, np.array([0, 2, 4]))}


@pytest.fixture(scope="module")
def stores(tmp_path_factory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("reader")
    for name, (frames, context) in SCENES.items():
        views, targets = write_scene(root, name, frames=frames, context=context)
    return views, targets


def in_memory(views_dir: Path, targets_dir: Path) -> list[dict[str, torch.Tensor]]:
    """The reference: every store read whole into memory (what train-splat did before)."""
    scenes = []
    for path in sorted(views_dir.glob("*.zarr")):
        views = read_views(path)
        _, members = open_store(targets_dir / path.name, "targets store", ("codes",))
        codes = torch.from_numpy(read(members["codes"]).astype(np.float32))
        scenes.append({
            "rgb": torch.from_numpy(views.rgb).permute(0, 3, 1, 2).float() / 255,
            "K": torch.from_numpy(views.K).float(),
            "c2w": torch.from_numpy(views.c2w).float(),
            "codes": crop_codes(codes, views.crop, views.rgb.shape[1:3]),
            "depth": torch.from_numpy(views.depth),
        })  # fmt: skip
    return scenes


def reference_batch(scenes: list[dict[str, torch.Tensor]], batch: Batch) -> tuple[Frames, Frames]:
    scene = scenes[batch.scene]

    def pick(rows: np.ndarray, codes: bool) -> Frames:
        index = torch.from_numpy(rows)
        return Frames(scene["rgb"][index], scene["K"][index], scene["c2w"][index],
                      scene["codes"][index] if codes else None, None)  # fmt: skip

    return pick(batch.context, False), pick(batch.targets, True)


def assert_same(got: Frames, want: Frames) -> None:
    for field in dataclasses.fields(Frames):
        a, b = getattr(got, field.name), getattr(want, field.name)
        assert (a is None) == (b is None), field.name
        if a is not None:
            assert a.dtype == b.dtype and torch.equal(a, b), field.name


@pytest.mark.parametrize("sampler", ["released", "fixed"])
def test_every_step_reads_the_frames_of_an_in_memory_store(stores, sampler):
    scenes, reference = open_scenes(*stores), in_memory(*stores)
    pools = [(s.n_frames, s.context) for s in scenes]
    for rank in (0, 1):
        for step in range(12):  # 9 context views of at most 7 frames: repeated rows too
            batch = sample_batch(pools, 9, 5, seed=3, step=step, rank=rank, sampler=sampler)
            for got, want in zip(
                read_batch(scenes, batch), reference_batch(reference, batch), strict=True
            ):
                assert_same(got, want)


def test_depth_is_read_only_when_asked_and_matches(stores):
    scene, reference = open_scenes(*stores)[1], in_memory(*stores)[1]
    rows = np.array([4, 0, 4])
    frames = scene.frames(rows, depth=True)
    assert torch.equal(frames.depth, reference["depth"][torch.from_numpy(rows)])
    assert scene.frames(rows).depth is None and scene.frames(rows, codes=False).codes is None


def test_training_steps_give_the_losses_of_the_in_memory_data(stores):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one thread: reductions in a fixed order
    try:
        losses = train_both(stores)
    finally:
        torch.set_num_threads(threads)
    assert losses[0] == losses[1] and len(set(losses[0])) == 3


def train_both(stores: tuple[Path, Path]) -> list[list[float]]:
    """Per-step losses of 3 steps from the same seed: on the reader's and on the reference's
    frames."""
    params = tiny_params(steps=3, context_views=3, target_views=2)
    scenes, reference = open_scenes(*stores), in_memory(*stores)
    pools = [(s.n_frames, s.context) for s in scenes]
    losses = []
    for read_views_of in (lambda b: read_batch(scenes, b), lambda b: reference_batch(reference, b)):
        torch.manual_seed(0)
        cfg = dataclasses.replace(params.model, code_dim=scenes[0].code_dim)
        model, loss_fn = build_model(cfg), SplatLoss(params.loss, params.lpips_net)
        optimizer, scheduler = make_optimizer(model, params)
        run = []
        for step in range(params.steps):
            batch = sample_batch(pools, 3, 2, params.seed, step, 0, params.view_sampler)
            loss, _ = step_loss(model, loss_fn, *read_views_of(batch))
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            scheduler.step()
            run.append(loss.item())
        losses.append(run)
    return losses


def test_a_flipped_byte_in_a_codes_chunk_is_caught_when_read(stores, tmp_path):
    views, targets = write_scene(tmp_path, frames=4)
    store = targets / "wall0000_00.zarr"
    shard = store / "codes" / "c" / "2" / "0" / "0" / "0"  # a shard of one frame
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    (scene,) = open_scenes(views, targets)  # opening checks presence, not bytes
    scene.frames(np.array([0, 1, 3]))
    with pytest.raises(InputError) as err:
        scene.frames(np.array([3, 2]))
    message = str(err.value)
    where = "array 'codes' shard c/2/0/0/0 inner chunk 0"
    assert message == f"{store}: {where} fails its CRC32C checksum (damaged)"


def test_frames_that_disagree_are_caught_at_open(tmp_path):
    views, _ = write_scene(tmp_path / "a", frames=4)
    _, targets = write_scene(tmp_path / "b", frames=5)
    with pytest.raises(InputError) as err:
        open_scenes(views, targets)
    assert str(err.value) == (
        f"{targets / 'wall0000_00.zarr'}: frame_ids differ from those of "
        f"{views / 'wall0000_00.zarr'}"
    )


def test_prefetch_reads_the_next_step_during_this_one_and_raises_in_order():
    started = threading.Event()

    def read(step: int) -> int:
        if step == 11:
            started.set()
        if step == 13:
            raise InputError(Path("store"), "damaged")
        return step * step

    steps = prefetched(read, range(10, 14))
    assert next(steps) == (10, 100)
    assert next(steps) == (11, 121) and started.is_set()
    assert next(steps) == (12, 144)
    with pytest.raises(InputError, match="damaged"):
        next(steps)
    assert list(prefetched(read, range(5, 5))) == []
