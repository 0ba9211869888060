"""Gradients of one training step on a fixed batch, alone (`single`) or under torchrun (`ddp`).

Run by test_training.py: both ranks get the same batch, so DDP's averaged gradients must
equal the single process's.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

import numpy as np
import torch
from freesplat.wall import tiny_params
from safetensors.torch import save_file
from torch.nn.parallel import DistributedDataParallel

from pipeline.core.distributed import process_group
from pipeline.freesplat.data import Batch, open_scene, read_batch
from pipeline.freesplat.losses import SplatLoss
from pipeline.freesplat.model import FreeSplat
from pipeline.stages.train_splat import step_loss


def main(root: Path, mode: str) -> None:
    params = tiny_params()
    scene = open_scene(root / "views" / "wall0000_00.zarr", root / "targets" / "wall0000_00.zarr")
    with process_group("cpu") as (rank, world, _):
        torch.manual_seed(0)
        loss_fn = SplatLoss(params.loss, params.lpips_net)
        model = FreeSplat(dataclasses.replace(params.model, code_dim=scene.code_dim))
        trained = DistributedDataParallel(model) if world > 1 else model
        views = read_batch([scene], Batch(0, np.array([0, 2]), np.array([1])))
        loss, _ = step_loss(trained, loss_fn, *views)
        loss.backward()
        grads = {n: p.grad.contiguous() for n, p in model.named_parameters()}
        name = "grads-single" if mode == "single" else f"grads-ddp-{rank}"
        save_file(grads, str(root / f"{name}.safetensors"))


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2])
