"""The evaluate stage on the real SQA3D test files: metrics files, tables and bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pipeline.artifacts.qa import Benchmarks
from pipeline.core.errors import InputError
from pipeline.metrics.score import ScoreParams
from pipeline.metrics.tables import RunSettings
from pipeline.stages import evaluate

FILES = {"sqa3d": ["sqa3d_{split}_questions.json", "sqa3d_{split}_annotations.json"]}
# Real SQA3D test questions (answers piano, right, no, down, window), hand-checked under leo:
# equal after cleaning, "to right" contains "right" (EM-R), equal, wrong, "window " contains.
PREDICTIONS = [
    (220602000002, "Piano.", "sceneA"),
    (220602000017, "To the right", "sceneA"),
    (220602000029, "no", "sceneA"),
    (220602000034, "up", "sceneB"),
    (220602000035, "the window .", "sceneB"),
]


@pytest.fixture
def workspace(fixtures: Path, tmp_path: Path) -> Path:
    """data/qa with the real SQA3D test files, our answers for five of them, and selections."""
    qa = tmp_path / "qa"
    qa.mkdir()
    shutil.copy(
        fixtures / "sqa3d_v1_balanced_questions_test_scannetv2.json",
        qa / FILES["sqa3d"][0].format(split="test"),
    )
    shutil.copy(
        fixtures / "sqa3d_v1_balanced_sqa_annotations_test_scannetv2.json",
        qa / FILES["sqa3d"][1].format(split="test"),
    )
    answers = tmp_path / "answers"
    answers.mkdir()
    (answers / "sqa3d.jsonl").write_text(
        "".join(
            json.dumps({"question_id": q, "scene_id": s, "prediction": p, "answers": []}) + "\n"
            for q, p, s in PREDICTIONS
        )
    )
    selected = tmp_path / "selected"
    selected.mkdir()
    for scene, blocks in (("sceneA", 2), ("sceneB", 3)):
        table = pa.table({"gaussian_id": pa.array([0], pa.int64())})
        table = table.replace_schema_metadata({"n_blocks": str(blocks)})
        pq.write_table(table, selected / f"{scene}.parquet")
    return tmp_path


def run(root: Path, datasets=("sqa3d",), blind: bool = False):
    return evaluate.run(
        ScoreParams(),
        Benchmarks(tuple(datasets), split="test", files=FILES),
        RunSettings(model="tiny", sampler="entropy", n_blocks=44, lora=False),
        root / "qa",
        root / "answers",
        root / "selected",
        root / "reports" / "metrics",
        root / "reports" / "tables.md",
        device="cpu",
        blind=blind,
    )


def test_metrics_files_and_the_paper_layout(workspace: Path):
    run(workspace)
    metrics = json.loads((workspace / "reports/metrics/sqa3d.json").read_text())
    assert (metrics["EM@1"], metrics["EM@1-R"], metrics["n"]) == (40.0, 80.0, 5)
    assert metrics["protocol"] == "leo" and metrics["visual_blocks"] == 2.5
    assert metrics["synthetic_scenes"] == 0  # sceneA, sceneB: not the demo's synthNNNN_00
    assert sorted(p.name for p in (workspace / "reports/metrics").iterdir()) == ["sqa3d.json"]
    text = (workspace / "reports/tables.md").read_text()
    ours = next(line for line in text.splitlines() if "**this run**" in line)
    assert "entropy, 44 blocks (used 2.5), zero-shot, `tiny`" in ours
    assert ours.endswith("| – | – | – | – | – | 40.0 | 80.0 |")  # ScanQA not answered here
    llava = "| LLaVA-OV [2D LMM (I)] (paper) | 50.0 | 13.0 | 29.4 | 15.6 | 32.5 | 25.4 | 35.8 |"
    assert llava in text
    assert "| LEO [Finetuned 3D LMM (PC+I)] (paper) | 101.4 | 20.0 | 49.2 | 24.5 | 47.6 |" in text
    assert (
        "| SplatTalk (zero-shot) [I] (paper) | 19.6 | 60.3 | 44.0 | 35.8 | 35.5 | 61.8 | 41.8 |"
        in text
    )


def test_the_blind_answers_get_their_metrics_and_the_row_beside_ours(workspace: Path):
    """Blind answers "no" (right for 1 of 5 under leo): 20.0 EM@1, next to our 40.0."""
    lines = (workspace / "answers" / "sqa3d.jsonl").read_text().splitlines()
    blind = [json.dumps({**json.loads(x), "prediction": "no"}) for x in lines]
    (workspace / "answers" / "sqa3d.blind.jsonl").write_text("\n".join(blind) + "\n")
    run(workspace, blind=True)
    metrics = json.loads((workspace / "reports/metrics/sqa3d.blind.json").read_text())
    assert (metrics["EM@1"], metrics["n"], metrics["visual_blocks"]) == (20.0, 5, 0.0)
    rows = [x for x in (workspace / "reports/tables.md").read_text().splitlines()
            if x.startswith("| **this run")]
    assert len(rows) == 4  # ours, then blind, in each table
    assert rows[1].startswith("| **this run, blind**: no visual tokens, `tiny`")
    assert rows[1].endswith("| – | – | – | – | – | 20.0 | 40.0 |")  # EM-R: "pia-no" holds "no"


def test_a_missing_answers_file_is_an_error_and_writes_nothing(workspace: Path):
    (workspace / "answers" / "sqa3d.jsonl").unlink()
    with pytest.raises(InputError, match=r"answers/sqa3d\.jsonl: answers file not found"):
        run(workspace)
    assert not (workspace / "reports").exists() or not any((workspace / "reports").iterdir())


def test_an_answered_scene_without_a_selection_is_an_error(workspace: Path):
    (workspace / "selected" / "sceneB.parquet").unlink()
    with pytest.raises(InputError, match=r"sceneB\.parquet: scene sceneB was answered"):
        run(workspace)
