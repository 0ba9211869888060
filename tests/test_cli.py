"""The `splattalk` app: help for every stage, seed override, the closing summary line."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from scannet_factory import make_scene
from typer.testing import CliRunner

from pipeline.artifacts.views import read_views
from pipeline.cli import app

runner = CliRunner()


def stage_names() -> list[str]:
    return sorted(cmd.name for cmd in app.registered_commands)


@pytest.mark.parametrize("stage", stage_names())
def test_every_stage_has_help(stage: str):
    result = runner.invoke(app, [stage, "--help"])
    assert result.exit_code == 0 and "--params" in result.output


def test_summary_line_and_seed_override(tmp_path: Path):
    make_scene(tmp_path / "scenes" / "scene0001_00", n_frames=12)
    params = tmp_path / "params.yaml"
    params.write_text("sample_frames:\n  count: 3\n  seed: 0\nscenes: {}\n")
    picks = {}
    for seed in (0, 1, 2):
        out = tmp_path / f"views{seed}"
        args = [
            "sample-frames",
            "--scenes-root",
            str(tmp_path / "scenes"),
            "--out",
            str(out),
            "--params",
            str(params),
            "--seed",
            str(seed),
        ]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
        summary = result.stderr.strip().splitlines()[-1]
        assert re.fullmatch(r"sample-frames: 1 scenes in [\d.]+ s \([\d.]+ scenes/s\); .*", summary)
        picks[seed] = read_views(out / "scene0001_00.zarr").context_views().frame_ids.tolist()
    assert len({tuple(p) for p in picks.values()}) > 1


def test_unknown_parameter_is_a_one_line_error(tmp_path: Path):
    params = tmp_path / "params.yaml"
    params.write_text("sample_frames:\n  cuont: 3\n")
    result = runner.invoke(app, ["sample-frames", "--params", str(params)])
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        f"splattalk sample-frames: error: {params} [sample_frames]: unknown parameter(s) cuont "
        "(line 2; did you mean count?)"
    )
