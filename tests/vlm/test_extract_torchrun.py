"""extract-tokens under the paper profiles' launcher: two ranks (rank 0 pruning a stale
scene while rank 1 writes) leave the bytes one process leaves."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from sampled_scenes import sample_scenes
from torchrun_harness import alone_and_on_two_ranks, params_file, splattalk

SCENES = {"scene0000_00": 5, "scene0001_00": 3, "scene0002_00": 4}


@pytest.mark.slow
def test_two_ranks_extract_and_prune_what_one_process_does(tiny_dir: Path, tmp_path: Path):
    views = sample_scenes(tmp_path / "data", SCENES)
    model = {"model": str(tiny_dir), "frames": 3, "batch_size": 2}
    params = params_file(tmp_path / "params.yaml", extract_tokens=model)

    def extract(out: Path, ranks: int, *args: str) -> str:
        return splattalk(["extract-tokens", "--params", str(params), "--views", str(views),
                          "--scans", str(views.parent / "scans.json"), "--out", str(out),
                          "--device", "cpu", *args], ranks).stderr  # fmt: skip

    stale = next(iter(SCENES))
    extract(tmp_path / "tokens", 1, "--scene", stale)
    shutil.rmtree(views / f"{stale}.zarr")  # its token store is now stale
    out, log = alone_and_on_two_ranks(tmp_path / "tokens", lambda o, r: extract(o, r, "--prune"))
    assert sorted(p.name for p in out.iterdir()) == [f"{s}.zarr" for s in list(SCENES)[1:]]
    assert "removed the token stores of 1 scene(s)" in log
    assert "extract-tokens[0/2]: 3 frames" in log and "1 scenes written" in log
    assert "extract-tokens[1/2]: 3 frames" in log
