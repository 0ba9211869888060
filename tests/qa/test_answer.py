"""The answer stage with the tiny model: one line per question, resumable, clear errors."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from pipeline.artifacts.qa import read_dataset
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import read_stamp
from pipeline.stages import answer
from pipeline.vlm.answerer import AnswerParams, finish
from pipeline.vlm.prompting import SceneInputs

DATASETS = ["scanqa", "sqa3d", "msqa"]


def _params(tiny_dir: Path, **overrides) -> AnswerParams:
    values = {"model": str(tiny_dir), "max_new_tokens": 4, "batch_size": 8, **overrides}
    return AnswerParams(**values)


def _run(params, qa_dir: Path, art, out: Path) -> list[Path]:
    return answer.run(params, qa_dir, art.inputs, out)


def _lines(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines()]


def test_one_line_per_question_then_up_to_date(tiny_dir: Path, qa_dir: Path, artifacts, tmp_path):
    out = tmp_path / "answers"
    written = _run(_params(tiny_dir, datasets=DATASETS), qa_dir, artifacts, out)
    assert sorted(p.name for p in written) == [f"{d}.jsonl" for d in sorted(DATASETS)]
    for dataset in DATASETS:
        questions = read_dataset(dataset, qa_dir, "val")
        lines = _lines(out / f"{dataset}.jsonl")
        assert [line["question_id"] for line in lines] == [q.question_id for q in questions]
        for line, q in zip(lines, questions, strict=True):
            assert line["question"] == q.text and line["answers"] == list(q.answers)
            assert isinstance(line["prediction"], str)
            assert ("type" in line) == (dataset == "msqa")
    before = (out / "scanqa.jsonl").read_bytes()
    assert _run(_params(tiny_dir, datasets=DATASETS), qa_dir, artifacts, out) == []
    assert (out / "scanqa.jsonl").read_bytes() == before
    assert not list(out.glob(".*.part-*"))


def test_resumes_from_a_part_file(tiny_dir: Path, qa_dir: Path, artifacts, tmp_path: Path):
    params = _params(tiny_dir, datasets=["scanqa"])
    full = tmp_path / "full"
    _run(params, qa_dir, artifacts, full)
    lines = (full / "scanqa.jsonl").read_text().splitlines()
    header = json.dumps({"fingerprint": read_stamp(full / "scanqa.jsonl")})
    resumed = tmp_path / "resumed"
    resumed.mkdir()
    fake = dict(json.loads(lines[0]), prediction="kept from the first run")
    part = [header, json.dumps(fake), '{"torn']  # a crash tore the last line
    (resumed / ".scanqa.jsonl.part-0-of-1").write_text("\n".join(part))
    _run(params, qa_dir, artifacts, resumed)
    got = _lines(resumed / "scanqa.jsonl")
    assert got[0]["prediction"] == "kept from the first run"
    assert [json.dumps(g) for g in got[1:]] == lines[1:]


def test_frames_baseline_answers_from_the_token_store(
    tiny_dir: Path, qa_dir: Path, artifacts, tmp_path: Path, selected_writer
):
    from pipeline.artifacts.tokens import create_tokens

    art = artifacts
    frames = tmp_path / "selected"
    tokens = tmp_path / "tokens"
    for scene in {q.scene_id for q in read_dataset("scanqa", qa_dir, "val")}:
        store = create_tokens(tokens / f"{scene}.zarr", 2, 729, 64, np.arange(2), {}, "none", 0)
        store[...] = np.ones((2, 729, 64), np.float16)
        selected_writer(frames / f"{scene}.parquet", np.arange(729) * 2, "frames", 1)
    out = tmp_path / "answers"
    inputs = SceneInputs(frames, tmp_path / "none", art.ae, tokens)
    answer.run(_params(tiny_dir, datasets=["scanqa"]), qa_dir, inputs, out)
    assert len(_lines(out / "scanqa.jsonl")) == len(read_dataset("scanqa", qa_dir, "val"))


def test_a_scene_without_gaussians_is_a_clear_error(
    tiny_dir: Path, qa_dir: Path, artifacts, tmp_path: Path
):
    art = artifacts
    gaussians = tmp_path / "gaussians"
    shutil.copytree(art.gaussians, gaussians)
    scene = read_dataset("scanqa", qa_dir, "val")[0].scene_id
    (gaussians / f"{scene}.parquet").unlink()
    out = tmp_path / "answers"
    with pytest.raises(InputError, match=f"scene {scene} has no processed Gaussians"):
        inputs = dataclasses.replace(art.inputs, gaussians=gaussians)
        answer.run(_params(tiny_dir, datasets=["scanqa"]), qa_dir, inputs, out)
    assert not (out / "scanqa.jsonl").exists()


def test_finish_removes_commas_only_in_the_released_protocol():
    assert finish("chair, table,  lamp", "released") == "chair table  lamp"
    assert finish("chair, table", "none") == "chair, table"


def test_the_released_protocol_is_our_answer_without_commas(
    tiny_dir: Path, qa_dir: Path, artifacts, tmp_path: Path, monkeypatch
):
    """No instruction and `postprocess: released`: each prediction is the unprocessed answer
    to the same prompt with its commas removed. The tiny model's greedy answers hold no
    comma, so a comma is put into each of its real outputs after the second character."""
    from pipeline.vlm.model import VLM

    real = VLM.generate_from_embeddings

    def with_commas(self, *args, **kwargs):
        return [f"{t[:2]}, {t[2:]}" for t in real(self, *args, **kwargs)]

    monkeypatch.setattr(VLM, "generate_from_embeddings", with_commas)
    protocol = dict(datasets=["scanqa"], instructions={}, max_new_tokens=6)
    _run(_params(tiny_dir, **protocol), qa_dir, artifacts, tmp_path / "raw")
    _run(_params(tiny_dir, **protocol, postprocess="released"), qa_dir, artifacts, tmp_path / "r")
    raw = [line["prediction"] for line in _lines(tmp_path / "raw" / "scanqa.jsonl")]
    released = [line["prediction"] for line in _lines(tmp_path / "r" / "scanqa.jsonl")]
    assert all(p.count(",") == 1 for p in raw), raw
    assert released == [p.replace(",", "") for p in raw]


def test_blind_answers_are_the_model_without_visual_tokens(
    tiny_dir: Path, qa_dir: Path, artifacts, tmp_path: Path
):
    """`answer.blind`: `<dataset>.blind.jsonl` holds what the VLM says to the bare question
    (no `<image>` in the prompt), asked here one by one through `VLM.generate`."""
    from pipeline.vlm.answerer import SHORT_ANSWER
    from pipeline.vlm.model import VLM

    out = tmp_path / "answers"
    params = dataclasses.replace(_params(tiny_dir, datasets=["scanqa"], blind=True),
                                 max_new_tokens=6)
    written = _run(params, qa_dir, artifacts, out)
    assert sorted(p.name for p in written) == ["scanqa.blind.jsonl", "scanqa.jsonl"]
    vlm = VLM.load(str(tiny_dir))
    questions = read_dataset("scanqa", qa_dir, "val")
    blind = _lines(out / "scanqa.blind.jsonl")
    assert [line["question_id"] for line in blind] == [q.question_id for q in questions]
    for line, q in list(zip(blind, questions, strict=True))[:4]:
        prompt = vlm.chat_prompt(f"{q.text}\n{SHORT_ANSWER}", 0)
        assert line["prediction"] == vlm.generate(prompt, max_new_tokens=6)
    assert _run(params, qa_dir, artifacts, out) == []
