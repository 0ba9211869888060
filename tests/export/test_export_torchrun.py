"""export-gaussians under the paper profiles' launcher: two ranks (rank 0 pruning a stale
scene while rank 1 writes) leave the bytes one process leaves."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import pytest
import torch
from freesplat.wall import tiny_params, write_scene
from torchrun_harness import alone_and_on_two_ranks, params_file, splattalk

from pipeline.freesplat.model import FreeSplat, save_model

SCENES = ("wall0000_00", "wall0001_00", "wall0002_00")


@pytest.mark.slow
def test_two_ranks_export_and_prune_what_one_process_does(tmp_path: Path):
    for name in SCENES:
        write_scene(tmp_path, name, frames=4, code_dim=8)
    torch.manual_seed(0)
    save_model(FreeSplat(dataclasses.replace(tiny_params().model, code_dim=8)).eval(),
               tmp_path / "splat")  # fmt: skip
    previews = {"preview_views": 2, "preview_scale": 3}
    params = params_file(tmp_path / "params.yaml", export_gaussians=previews)

    def export(out: Path, ranks: int, *args: str) -> str:
        return splattalk(["export-gaussians", "--params", str(params), "--views",
                          str(tmp_path / "views"), "--splat", str(tmp_path / "splat"),
                          "--out", str(out / "gaussians"), "--previews", str(out / "previews"),
                          "--device", "cpu", *args], ranks).stderr  # fmt: skip

    export(tmp_path / "out", 1, "--scene", SCENES[0])
    shutil.rmtree(tmp_path / "views" / f"{SCENES[0]}.zarr")  # its exports are now stale
    out, log = alone_and_on_two_ranks(tmp_path / "out", lambda o, r: export(o, r, "--prune"))
    assert sorted(p.name for p in (out / "previews").iterdir()) == [f"{s}.png" for s in SCENES[1:]]
    assert "removed the exports of 1 scene(s)" in log
    assert "export-gaussians[0/2]: 1 scenes" in log and "1 exported" in log
    assert "export-gaussians[1/2]: 1 scenes" in log
