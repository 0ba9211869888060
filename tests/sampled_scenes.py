"""Small export-layout scenes run through the real index-scans and sample-frames commands:
the views stores and scan manifest that the VLM stages read."""

from __future__ import annotations

import shutil
from pathlib import Path

from scannet_factory import make_scene

SAMPLE_PARAMS = "scenes: {}\nsample_frames:\n  count: 2\n  pool: 0\n"


def sample_scenes(root: Path, scenes: dict[str, int]) -> Path:
    """Export-layout scenes under `root/scenes` (`scenes`: id -> frames, frame i grey 10 i),
    indexed into `root/scans.json` and sampled into `root/views` by the real commands;
    returns the views folder (rerun it after changing a scene: both commands resume)."""
    from typer.testing import CliRunner

    from pipeline.cli import app

    for scene, n_frames in scenes.items():
        folder = root / "scenes" / scene
        if folder.exists():
            shutil.rmtree(folder)
        make_scene(folder, n_frames)
    params = root / "sample.yaml"
    params.write_text(SAMPLE_PARAMS)
    for args in (
        ["index-scans", "--scenes-root", str(root / "scenes"), "--out", str(root / "scans.json")],
        ["sample-frames", "--scans", str(root / "scans.json"), "--out", str(root / "views")],
    ):
        result = CliRunner().invoke(app, [*args, "--params", str(params)])
        assert result.exit_code == 0, result.output
    return root / "views"
