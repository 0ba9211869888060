"""Training checkpoints without pickles: tensors in safetensors, scalars in JSON.

`<dir>/step-<NNNNNNNN>/` holds model.safetensors, optimizer.safetensors (Adam's per-parameter
state) and state.json (step, run fingerprint, optimizer param groups, scheduler state). Each
is written atomically; only the newest `keep` are kept.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import torch
from safetensors.torch import save_file

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.ownership import folder_of
from pipeline.core.weights import load_weights, read_json_object

STATE = "state.json"
CHECKPOINT = folder_of(
    "a training checkpoint", ["model.safetensors", "optimizer.safetensors", STATE], STATE
)


def _optimizer_tensors(optimizer: torch.optim.Optimizer) -> dict[str, torch.Tensor]:
    """Adam's state {param index: {name: tensor}} flattened to `<index>.<name>` keys."""
    return {
        f"{index}.{name}": value.detach().cpu().contiguous()
        for index, state in optimizer.state_dict()["state"].items()
        for name, value in state.items()
    }


def save_checkpoint(
    root: Path,
    step: int,
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    fingerprint: str,
    keep: int,
) -> Path:
    """Write the checkpoint of `step` (the number of steps done) and prune older ones."""
    final = root / f"step-{step:08d}"
    with atomic_path(final, CHECKPOINT) as tmp:
        tmp.mkdir()
        model_state = {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()}
        save_file(model_state, str(tmp / "model.safetensors"))
        save_file(_optimizer_tensors(optimizer), str(tmp / "optimizer.safetensors"))
        state = {
            "step": step,
            "fingerprint": fingerprint,
            "param_groups": optimizer.state_dict()["param_groups"],
            "scheduler": scheduler.state_dict(),
        }
        (tmp / STATE).write_text(json.dumps(state, indent=2) + "\n")
    for old in checkpoints(root)[:-keep]:
        shutil.rmtree(old)
    return final


def checkpoints(root: Path) -> list[Path]:
    """Finished checkpoints under `root`, oldest first."""
    return sorted(p for p in root.glob("step-*") if (p / STATE).is_file())


def latest_state(root: Path, fingerprint: str) -> tuple[Path, dict[str, Any]] | None:
    """The newest checkpoint of the run with `fingerprint`, or None (other runs' are ignored)."""
    for path in reversed(checkpoints(root)):
        state = read_json_object(path / STATE)
        if "fingerprint" not in state:
            raise InputError(path / STATE, "not a checkpoint state (no 'fingerprint')")
        if state["fingerprint"] == fingerprint:
            return path, state
    return None


def load_checkpoint(
    path: Path,
    state: dict[str, Any],
    model: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
) -> int:
    """Restore model, optimizer and scheduler in place; returns the number of steps done."""
    device = next(model.parameters()).device
    model.load_state_dict(load_weights(path / "model.safetensors", device))
    per_param: dict[int, dict[str, torch.Tensor]] = {}
    for key, value in load_weights(path / "optimizer.safetensors", device).items():
        index, name = key.split(".", 1)
        per_param.setdefault(int(index), {})[name] = value
    optimizer.load_state_dict({"state": per_param, "param_groups": state["param_groups"]})
    scheduler.load_state_dict(state["scheduler"])
    return int(state["step"])
