"""Per-scene stages under `torchrun`: which scenes this rank takes, on which device.

Rank r of W takes scenes[r::W] (the ranks never talk to each other, so one that fails can be
rerun alone); rank 0 alone tidies the shared output folder.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from pathlib import Path

import torch

from pipeline.runtime import resolve_device


@dataclasses.dataclass(frozen=True)
class Shard:
    """This process's slice of the scenes: rank r of `world` takes scenes[r::world]."""

    rank: int = 0
    world: int = 1

    @classmethod
    def from_env(cls) -> Shard:
        """RANK / WORLD_SIZE as torchrun sets them; one process by default."""
        rank, world = int(os.environ.get("RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))
        if not 0 <= rank < world:
            raise ValueError(f"RANK {rank} is outside WORLD_SIZE {world}")
        return cls(rank, world)


def device_for_rank(device: str) -> torch.device:
    """`--device` resolved; under torchrun each process takes GPU LOCAL_RANK."""
    resolved = resolve_device(device)
    if resolved.type == "cuda" and resolved.index is None and "LOCAL_RANK" in os.environ:
        return torch.device("cuda", int(os.environ["LOCAL_RANK"]))
    return resolved


def prune_stale(out: Path, keep: set[str], suffixes: tuple[str, ...] = (".zarr",)) -> list[str]:
    """Remove finished per-scene outputs (`<scene><suffix>`, files or folders) of scenes not in
    `keep`: DVC `persist` outputs outlive the scenes they were made for."""
    gone = set()
    for path in sorted(out.iterdir()):
        if path.suffix in suffixes and not path.name.startswith(".") and path.stem not in keep:
            if path.is_dir():
                shutil.rmtree(path)
            else:
                path.unlink()
            gone.add(path.stem)
    return sorted(gone)
