"""export-gaussians under the paper profiles' launcher: two ranks (rank 0 pruning a stale
scene while rank 1 writes) leave the bytes one process leaves."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
import torch
from cli_harness import digest
from freesplat.wall import tiny_params, write_scene
from torchrun_harness import params_file, splattalk

from pipeline.freesplat.model import FreeSplat, save_model

SCENES = ("wall0000_00", "wall0001_00", "wall0002_00")


def export(root: Path, params: Path, out: Path, ranks: int, *args: str) -> str:
    """Export `root`'s views into `out` (gaussians/, previews/); the log."""
    args = ("export-gaussians", "--params", str(params), "--views", str(root / "views"),
            "--splat", str(root / "splat"), "--out", str(out / "gaussians"),
            "--previews", str(out / "previews"), "--device", "cpu", *args)  # fmt: skip
    return splattalk(list(args), ranks).stderr


@pytest.mark.slow
def test_two_ranks_export_and_prune_what_one_process_does(tmp_path: Path):
    for name in SCENES:
        write_scene(tmp_path, name, frames=4, code_dim=8)
    torch.manual_seed(0)
    save_model(FreeSplat(dataclasses.replace(tiny_params().model, code_dim=8)).eval(),
               tmp_path / "splat")  # fmt: skip
    params = params_file(tmp_path / "params.yaml",
                         export_gaussians={"preview_views": 2, "preview_scale": 3})  # fmt: skip
    export(tmp_path, params, tmp_path / "before", 1, "--scene", SCENES[0])
    shutil.rmtree(tmp_path / "views" / f"{SCENES[0]}.zarr")  # its exports are now stale
    outs = {ranks: tmp_path / f"out-{ranks}" for ranks in (1, 2)}
    logs = {}
    for ranks, out in outs.items():
        shutil.copytree(tmp_path / "before", out)
        logs[ranks] = export(tmp_path, params, out, ranks, "--prune")
    assert digest(outs[1]) == digest(outs[2])
    assert sorted(p.name for p in (outs[2] / "previews").iterdir()) == [
        f"{s}.png" for s in SCENES[1:]
    ]
    assert "removed the exports of 1 scene(s)" in logs[2]
    assert "export-gaussians[0/2]: 1 scenes" in logs[2] and "1 exported" in logs[2]
    assert "export-gaussians[1/2]: 1 scenes" in logs[2]
