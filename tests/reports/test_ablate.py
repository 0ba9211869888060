"""`splattalk ablate`'s grid, its reading of real `dvc exp show --json`, and its report."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from PIL import Image

from pipeline.core.errors import InputError
from pipeline.stages import ablate


def test_the_grid_is_the_papers_two_ablations():
    grid = ablate.variants(ablate.AblateParams())
    assert [(v.name, v.override) for v in grid] == [
        ("ablate-sampler-entropy", "sampler=entropy"),
        ("ablate-sampler-fps", "sampler=fps"),
        ("ablate-sampler-random", "sampler=random"),
        ("ablate-sampler-density", "sampler=density"),
        ("ablate-sampler-frames", "sampler=frames"),
        ("ablate-blocks-1", "select_tokens.n_blocks=1"),
        ("ablate-blocks-44", "select_tokens.n_blocks=44"),
    ]


@pytest.mark.parametrize(
    ("params", "message"),
    [
        (
            ablate.AblateParams(samplers=["entropy", "kmeans"]),
            "samplers must be a list of strings, each one of entropy, fps, random, density, "
            'frames, not ["entropy", "kmeans"]',
        ),
        (ablate.AblateParams(blocks=[0]), "blocks must be a list of integers, each >= 1, not [0]"),
    ],
)
def test_a_bad_grid_is_an_error(params: ablate.AblateParams, message: str):
    with pytest.raises(InputError) as err:
        ablate.variants(params)
    assert str(err.value) == f"ablate params: {message}"


def test_experiment_metrics_from_real_exp_show(fixtures: Path):
    show = json.loads((fixtures / "dvc_exp_show_ablate.json").read_text())
    results = ablate.experiment_metrics(show)
    assert sorted(results) == ["ablate-blocks-1", "ablate-sampler-fps"]  # not workspace, main
    for name, blocks in (("ablate-blocks-1", 1.0), ("ablate-sampler-fps", 2.0)):
        assert sorted(results[name]) == ["msqa", "scanqa", "sqa3d"]
        assert {m["visual_blocks"] for m in results[name].values()} == {blocks}
    assert results["ablate-sampler-fps"]["scanqa"]["n"] == 24


def test_the_newest_record_of_a_name_wins():
    old = {"name": "ablate-blocks-1", "data": {"timestamp": "2026-01-01T00:00:00", "metrics": {}}}
    new = {
        "name": "ablate-blocks-1",
        "data": {
            "timestamp": "2026-02-01T00:00:00",
            "metrics": {"reports/metrics/sqa3d.json": {"data": {"EM@1": 7.0}}},
        },
    }
    assert ablate.experiment_metrics([new, {"experiments": [old]}]) == {
        "ablate-blocks-1": {"sqa3d": {"EM@1": 7.0}}
    }


def test_report_only_writes_tables_and_chart(fixtures: Path, tmp_path: Path, monkeypatch):
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    show = (fixtures / "dvc_exp_show_ablate.json").read_text()
    calls = []

    def fake_dvc(args, repo):
        calls.append(args)
        return show

    monkeypatch.setattr(ablate, "dvc", fake_dvc)
    params = ablate.AblateParams(samplers=["fps"], blocks=[1])
    md, png = tmp_path / "reports" / "ablations.md", tmp_path / "reports" / "ablations.png"
    ablate.run(params, "entropy", tmp_path, md, png, report_only=True)
    assert calls == [["exp", "show", "--json"]]  # report-only queues nothing
    text = md.read_text()
    assert "| `ablate-sampler-fps`: fps | 0.0 |" in text
    assert "| `ablate-blocks-1`: 1 block (729 tokens) | 0.0 |" in text
    # The paper's Table 4 cells sit under ScanQA, SQA3D and MSR3D EM@1 and EM@1-R;
    # its Table 3 is a table of its own, in its printed columns, two decimals for Avg.
    assert '| Random (paper) | 17.0 | 13.8 | 62.1 | 14.0 | 26.73 |' in text
    assert '| Method | EM@1 | "METEOR" | "ROUGE" | "SPICE" | Avg |' in text
    assert (
        "| 44 blocks (32,076 tokens) (paper) | – | – | – | 17.1 | 32.2 | 26.1 | 41.3 | – | 14.1 "
        "| 23.3 |" in text
    )
    with Image.open(png) as image:
        assert image.format == "PNG" and image.width > 200


def test_missing_experiments_are_reported_after_the_tables(fixtures, tmp_path, monkeypatch):
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    show = (fixtures / "dvc_exp_show_ablate.json").read_text()
    monkeypatch.setattr(ablate, "dvc", lambda args, repo: show)
    md = tmp_path / "ablations.md"
    params = ablate.AblateParams(samplers=["fps", "random"], blocks=[1])
    with pytest.raises(InputError, match="no results for ablate-sampler-random"):
        ablate.run(params, "entropy", tmp_path, md, tmp_path / "a.png", report_only=True)
    assert "Failed or missing experiments: ablate-sampler-random." in md.read_text()


def test_outside_a_dvc_repository_is_an_error(tmp_path: Path):
    with pytest.raises(InputError, match="not a git repository with a dvc.yaml"):
        ablate.run(
            ablate.AblateParams(), "entropy", tmp_path, tmp_path / "a.md", tmp_path / "a.png"
        )


def test_report_only_tabulates_experiments_chosen_by_name(fixtures, tmp_path, monkeypatch):
    subprocess.run(["git", "init", "-q", str(tmp_path)], check=True)
    (tmp_path / "dvc.yaml").write_text("stages: {}\n")
    show = (fixtures / "dvc_exp_show_ablate.json").read_text()
    monkeypatch.setattr(ablate, "dvc", lambda args, repo: show)
    md, png = tmp_path / "ablations.md", tmp_path / "ablations.png"
    names = ["ablate-blocks-1", "mine"]
    with pytest.raises(InputError, match="no results for mine"):
        ablate.run(ablate.AblateParams(), "entropy", tmp_path, md, png, True, names)
    text = md.read_text()
    assert "## Experiments" in text and "| `ablate-blocks-1` | 0.0 |" in text
    assert "ablate-sampler-fps" not in text and "missing experiments: mine." in text
    assert "n/a (24 of 24 unscored)" in text  # the fixture's judge scored no reply


def test_experiments_without_report_only_is_an_error(tmp_path: Path):
    with pytest.raises(InputError, match="use it with --report-only"):
        ablate.run(ablate.AblateParams(), "entropy", tmp_path, tmp_path / "a.md",
                   tmp_path / "a.png", experiments=["mine"])  # fmt: skip
