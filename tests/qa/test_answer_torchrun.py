"""The answer stage under the paper profiles' launcher: two gloo ranks with uneven loads
write the bytes one process writes."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from torchrun_harness import alone_and_on_two_ranks, params_file, splattalk

from pipeline.artifacts.qa import read_dataset

SCANQA = "ScanQA_v1.0_train.json"


def uneven_qa(qa_dir: Path, out: Path) -> Path:
    """`qa_dir` with one ScanQA training question left for the second scene (sorted), so
    rank 1 answers far fewer questions than rank 0 and waits for it at the barrier."""
    shutil.copytree(qa_dir, out)
    questions = json.loads((out / SCANQA).read_text())
    scenes = sorted({q["scene_id"] for q in questions})
    late = [q for q in questions if q["scene_id"] == scenes[1]]
    kept = [q for q in questions if q["scene_id"] != scenes[1]] + late[:1]
    (out / SCANQA).write_text(json.dumps(kept))
    return out


@pytest.mark.slow
def test_two_ranks_answer_what_one_process_answers(tiny_dir, qa_dir, artifacts, tmp_path):
    qa = uneven_qa(qa_dir, tmp_path / "qa")
    answer = {"model": str(tiny_dir), "datasets": ["scanqa", "msqa"], "split": "train",
              "max_new_tokens": 4, "blind": True}  # fmt: skip
    params = params_file(tmp_path / "params.yaml", answer=answer, distributed={"timeout_s": 600})
    art = artifacts

    def answer_on(out: Path, ranks: int) -> str:
        return splattalk(["answer", "--params", str(params), "--qa", str(qa), "--selected",
                          str(art.selected), "--gaussians", str(art.gaussians), "--ae",
                          str(art.ae), "--tokens", str(art.tokens), "--out", str(out),
                          "--device", "cpu"], ranks).stderr  # fmt: skip

    (tmp_path / "answers").mkdir()
    out, log = alone_and_on_two_ranks(tmp_path / "answers", answer_on)
    assert len(list(out.iterdir())) == 8  # 4 answer files and their stamps, no part left
    assert len({q.scene_id for q in read_dataset("scanqa", qa, "train")}) == 2
    # (8 scanqa + 8 msqa) and (1 + 8) questions, each with and without the visual tokens
    assert "answer[0/2]: 32 questions" in log and "answer[1/2]: 18 questions" in log
