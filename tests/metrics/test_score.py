"""`score` on SQA3D's real test annotations, `run`'s JSON output, and argument errors."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from pipeline.core.errors import InputError
from pipeline.metrics.score import ScoreParams, score
from pipeline.stages.score import run

SQA3D = "sqa3d_v1_balanced_sqa_annotations_test_scannetv2.json"
# Real test questions (answers: piano, right, no, down, window) with hand-written predictions.
PREDICTIONS = [
    (220602000002, "Piano."),  # cleaned: equal
    (220602000017, "To the right"),  # cleaned "to right": contains "right" -> EM-R only
    (220602000029, "no"),  # raw equal
    (220602000034, "up"),  # wrong
    (220602000035, "the window ."),  # chatscene "window"; leo "window " contains "window"
]


def write_predictions(path: Path) -> Path:
    path.write_text(
        "".join(
            json.dumps({"question_id": qid, "scene_id": "s", "prediction": p}) + "\n"
            for qid, p in PREDICTIONS
        )
    )
    return path


@pytest.mark.parametrize(
    ("protocol", "em", "em_r"),
    [("leo", 40.0, 80.0), ("chatscene", 60.0, 80.0), ("scanqa", 20.0, None)],
)
def test_sqa3d_exact_match(fixtures: Path, tmp_path: Path, protocol: str, em: float, em_r):
    preds = write_predictions(tmp_path / "sqa3d.jsonl")
    metrics = score("sqa3d", preds, fixtures / SQA3D, protocol)
    assert (metrics["EM@1"], metrics["EM@1-R"]) == (pytest.approx(em), em_r and pytest.approx(em_r))
    assert metrics["n"] == 5 and metrics["unanswered"] == 3519 - 5
    assert "CIDEr" not in metrics


def test_run_writes_the_metrics_file_atomically(fixtures: Path, tmp_path: Path):
    preds = write_predictions(tmp_path / "sqa3d.jsonl")
    out = tmp_path / "reports" / "sqa3d.json"
    metrics = run(ScoreParams(), "sqa3d", preds, fixtures / SQA3D, out)
    assert json.loads(out.read_text()) == metrics
    assert [p.name for p in out.parent.iterdir()] == ["sqa3d.json"]


def test_bad_arguments_are_one_line_errors(fixtures: Path, tmp_path: Path):
    preds = write_predictions(tmp_path / "sqa3d.jsonl")
    with pytest.raises(InputError, match="unknown protocol"):
        score("sqa3d", preds, fixtures / SQA3D, "exact")
    with pytest.raises(InputError, match="unknown dataset"):
        score("scannet", preds, fixtures / SQA3D)
    with pytest.raises(InputError, match="predictions file not found"):
        score("sqa3d", tmp_path / "none.jsonl", fixtures / SQA3D)


def test_spice_is_reported_unavailable_never_raised(monkeypatch: pytest.MonkeyPatch):
    from pycocoevalcap.spice.spice import Spice

    from pipeline.metrics import captions

    def fail(self, gts, res):
        raise subprocess.CalledProcessError(1, ["java", "-jar", "spice-1.0.jar"])

    monkeypatch.setattr(captions, "spice_unavailable", lambda: None)
    monkeypatch.setattr(Spice, "__init__", lambda self: None)  # no CoreNLP download
    monkeypatch.setattr(Spice, "compute_score", fail)
    value, status = captions.spice_score(["brown"], [["brown"]])
    assert value is None and status.startswith("unavailable: SPICE failed (CalledProcessError")
    monkeypatch.undo()
    monkeypatch.setattr(captions.shutil, "which", lambda name: None)
    assert captions.spice_score(["a"], [["a"]]) == (None, "unavailable: no Java runtime on PATH")
