"""Where this process runs and how it talks to the others under `torchrun`.

Per-scene stages shard scenes by rank (rank r of W takes scenes[r::W]) and never need the
others, except `answer`, whose ranks wait for each other and let rank 0 merge their parts.
Training stages (train-ae, train-splat) run DDP inside `process_group`, which also tears
the group down again. One process (no `torchrun`) is the default and needs none of this.
The `distributed` params section says how `dvc repro` launches those stages and how long
a rank waits for the others (`DistributedParams`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import os
import re
import shlex
from collections.abc import Iterator

import torch
import torch.distributed as dist

from pipeline.core.errors import InputError
from pipeline.core.params import param, shown

# Answer's ranks wait at a barrier for the slowest one: with uneven loads (up to 1,024 new
# tokens a question) that is far beyond NCCL's default 10 minutes.
DEFAULT_TIMEOUT_S = 7200.0


def _parses(command: str) -> bool:
    try:
        shlex.split(command)
    except ValueError:
        return False
    return True


@dataclasses.dataclass(frozen=True)
class DistributedParams:
    """The `distributed` section: how `dvc repro` starts the sharded and DDP stages.

    `launcher` prefixes their commands in dvc.yaml (`torchrun --standalone --nproc-per-node 8
    --no-python`: one process per GPU; "" = one process); `timeout_s` is how long every
    collective and barrier of the process group waits for the other ranks."""

    launcher: str = ""
    timeout_s: float = param(DEFAULT_TIMEOUT_S, gt=0)

    def relations(self) -> list[tuple[bool, str]]:
        problem = f"launcher must split as a shell command (shlex), not {shown(self.launcher)}"
        return [(_parses(self.launcher), problem)]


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


def resolve_device(device: str) -> torch.device:
    """`--device` as a torch device: `auto` (CUDA when present, else CPU), `cpu`, `cuda` or
    `cuda:N`; another name, or CUDA that is not there, is a one-line `InputError`."""
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if device == "cpu":
        return torch.device("cpu")
    if not re.fullmatch(r"cuda(:\d+)?", device):
        raise InputError("--device", f"must be auto, cpu, cuda or cuda:N, not {shown(device)}")
    count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if count == 0:
        raise InputError("--device", f"{device} was asked for but no CUDA device is available")
    resolved = torch.device(device)
    if resolved.index is not None and resolved.index >= count:
        raise InputError("--device", f"{device} was asked for but there are {count} CUDA device(s)")
    return resolved


def device_for_rank(device: str) -> torch.device:
    """`--device` resolved; under torchrun each process takes GPU LOCAL_RANK."""
    resolved = resolve_device(device)
    if resolved.type == "cuda" and resolved.index is None and "LOCAL_RANK" in os.environ:
        return torch.device("cuda", int(os.environ["LOCAL_RANK"]))
    return resolved


def is_distributed() -> bool:
    return dist.is_available() and dist.is_initialized()


@contextlib.contextmanager
def process_group(
    device: str, timeout_s: float = DEFAULT_TIMEOUT_S
) -> Iterator[tuple[int, int, torch.device]]:
    """(rank, world size, device); under torchrun (WORLD_SIZE > 1) a process group around it,
    NCCL on GPUs and gloo on CPU, whose collectives and barriers time out after `timeout_s`,
    destroyed on the way out."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    target = device_for_rank(device)
    if world == 1:
        yield 0, 1, target
        return
    if target.type == "cuda":
        torch.cuda.set_device(target)
    backend = "nccl" if target.type == "cuda" else "gloo"
    dist.init_process_group(backend, timeout=datetime.timedelta(seconds=timeout_s))
    try:
        yield dist.get_rank(), world, target
    finally:
        dist.destroy_process_group()


def barrier() -> None:
    """Wait for every rank (nothing to wait for outside a process group)."""
    if is_distributed():
        dist.barrier()


def sum_over_ranks(values: torch.Tensor) -> torch.Tensor:
    """Sum a tensor over ranks, in place (itself when not distributed)."""
    if is_distributed():
        dist.all_reduce(values)
    return values


def mean_over_ranks(terms: dict[str, float], device: torch.device) -> dict[str, float]:
    """Average logged scalars over ranks (so every rank sees a non-finite loss anywhere)."""
    if not is_distributed():
        return terms
    values = torch.tensor(list(terms.values()), dtype=torch.float64, device=device)
    sum_over_ranks(values)
    return dict(zip(terms, (values / dist.get_world_size()).tolist(), strict=True))
