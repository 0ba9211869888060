"""The paper's DAG on a user's real-layout data: `dvc repro` in a temporary clone.

The user's folder `user/` (committed in the clone, so `git status` sees any write) holds two
scenes in the ScanNet export layout named like real ScanNet scans (rendered by the synth
writer, renamed), ScanNet-style split files, the real ScanQA val and SQA3D test records of
scene0426_00 and scene0257_00 (tests/fixtures/real_layout), an MSQA file in MSR3D's format,
and the tiny model. scene0257_00 is listed and asked about but not exported: it is skipped
with a count and its questions are left out. The run is the paper profile with the tiny
widths (`paper-tiny`), switched to with `splattalk profile` and back.
"""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import pytest
import yaml
from test_pipeline_e2e import (  # noqa: F401 (clone is a fixture)
    assert_up_to_date,
    clone,
    run,
    sh,
    stages_ran,
)

from pipeline.stages import make_tiny_vlm, synth

FIXTURES = Path(__file__).resolve().parent / "fixtures" / "real_layout"
SCENES = {"synth0000_00": "scene0000_00", "synth0001_00": "scene0426_00"}  # train, val
MODEL = "user/models/tiny-llava-ov"


def tiny_paper(profiles: Path) -> dict:
    """profiles/paper.yaml on the user's folders, with the demo's widths and short training."""
    paper = yaml.safe_load((profiles / "paper.yaml").read_text())
    demo = yaml.safe_load((profiles / "demo.yaml").read_text())
    profile = copy.deepcopy(paper)
    profile |= {
        "scenes_root": "user/scannet/scans",
        "qa_root": "user/benchmarks",
        "splits_root": "user/scannet/splits",
    }
    profile["scenes"]["missing"] = "skip"
    for section in ("train_ae", "encode_targets", "export_gaussians"):
        profile[section] = demo[section]
    released = {k: paper["train_splat"][k] for k in ("view_sampler", "cycle_momentum")}
    short = {"steps": 4, "pct_start": 0.3, "checkpoint_every": 4}
    profile["train_splat"] = demo["train_splat"] | released | short
    profile["train_splat"]["scene_list"] = "user/benchmarks/ScanQA_v1.0_train.json"
    paper_model = paper["train_splat"]["model"]  # the released network at the demo's widths
    profile["train_splat"]["model"] = demo["train_splat"]["model"] | {
        k: paper_model[k] for k in ("mode", "color_from_pixels")
    }  # fmt: skip
    profile["sample_frames"]["count"] = 4
    profile["train_ae"]["epochs"] = 2
    profile["select_tokens"] |= {"n_blocks": 1, "chunk": 8192}
    profile["extract_tokens"] |= {"model": MODEL, "batch_size": 16, "dtype": "auto"}  # fp16: GPU
    profile["answer"] |= {"model": MODEL, "max_new_tokens": 4, "dtype": "auto"}  # 1,024: slow
    profile["score"] |= {"judge": MODEL, "judge_max_new_tokens": 4}
    profile["distributed"]["launcher"] = ""  # one process on this CPU, not 8 GPUs
    return profile


@pytest.fixture(scope="module")
def checkout(clone: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:  # noqa: F811
    """The clone with the user's data committed and the `paper-tiny` profile beside the others."""
    user = clone / "user"
    rendered = tmp_path_factory.mktemp("rendered")
    small = synth.SynthParams(
        n_train_scenes=1, n_val_scenes=1, frames_per_scene=8, color_width=128,
        color_height=96, depth_width=64, depth_height=48, questions_per_scene=0,
    )  # fmt: skip
    synth.run(small, rendered / "scenes", rendered / "qa", rendered / "splits")
    for made, real in SCENES.items():
        shutil.move(rendered / "scenes" / made, user / "scannet" / "scans" / real)
    for name in ("scannetv2_train.txt", "scannetv2_val.txt"):
        (user / "scannet" / "splits").mkdir(parents=True, exist_ok=True)
        shutil.copy(FIXTURES / name, user / "scannet" / "splits" / name)
    (user / "benchmarks").mkdir()
    for path in FIXTURES.glob("*.json"):
        shutil.copy(path, user / "benchmarks" / path.name)
    # ScanQA's training questions name the 3D model's training scenes (hand-made, one record)
    train = {"scene_id": "scene0000_00", "question_id": "train-scene0000_00-0",
             "answers": ["a chair"], "question": "What is by the door?", "object_ids": [1],
             "object_names": ["chair"]}  # fmt: skip
    (user / "benchmarks" / "ScanQA_v1.0_train.json").write_text(json.dumps([train]))
    make_tiny_vlm.run(make_tiny_vlm.TinyVLMParams(), user / "benchmarks", clone / MODEL)
    profile = yaml.safe_dump(tiny_paper(clone / "profiles"), sort_keys=False)
    (clone / "profiles" / "paper-tiny.yaml").write_text(profile)
    sh(["git", "add", "user", "profiles"], clone)
    sh(["git", "commit", "-q", "-m", "the user's data"], clone)
    return clone


def failed_repro(repo: Path) -> str:
    done = run(["dvc", "repro"], repo)
    assert done.returncode != 0, done.stdout
    return done.stdout + done.stderr


@pytest.mark.slow
def test_the_paper_profile_stops_at_once_naming_a_missing_root_or_model(checkout: Path):
    assert "is now" in sh(["splattalk", "profile", "paper"], checkout)
    out = failed_repro(checkout)
    assert "splattalk synth: error: params.yaml: scenes_root: no folder data/scannet/scans" in out
    assert stages_ran(out) == {"synth"}, out
    made = [checkout / "data" / "scannet" / "scans", checkout / "data" / "scannet" / "splits",
            checkout / "data" / "benchmarks"]  # fmt: skip
    for folder in made:
        folder.mkdir(parents=True)
    try:
        out = failed_repro(checkout)
    finally:
        for folder in made:
            shutil.rmtree(folder)
    line = ("splattalk synth: error: params.yaml: extract_tokens.model: no model "
            "directory data/models/llava-onevision-qwen2-7b-ov-hf")  # fmt: skip
    assert line in out and stages_ran(out) == {"synth"}, out
    assert "is now" in sh(["splattalk", "profile", "demo"], checkout)
    assert sh(["git", "status", "--porcelain", "--", "params.yaml"], checkout) == ""


@pytest.mark.slow
def test_dvc_repro_runs_the_paper_dag_on_the_users_data_without_writing_it(checkout: Path):
    sh(["splattalk", "profile", "paper-tiny"], checkout)
    out = sh(["dvc", "repro"], checkout)
    assert "index-scans: skipped 1 listed scene(s) not in user/scannet/scans" in out, out
    assert "answer: scanqa: 2 of 5 questions left out, their 1 scene(s)" in out, out
    data = checkout / "data"
    assert [p.name for p in (data / "synth").iterdir()] == ["disabled.json"]
    assert sorted(p.stem for p in (data / "views").glob("*.zarr")) == sorted(SCENES.values())
    for dataset, asked in (("scanqa", 5), ("sqa3d", 5), ("msqa", 2)):
        lines = (data / "answers" / f"{dataset}.jsonl").read_text().splitlines()
        assert {json.loads(line)["scene_id"] for line in lines} == {"scene0426_00"}
        metrics = json.loads((checkout / "reports" / "metrics" / f"{dataset}.json").read_text())
        assert metrics["n"] == len(lines) and metrics["unanswered"] == asked - len(lines)
        assert metrics["visual_blocks"] == 1.0
        assert metrics["trained_on_evaluated_scenes"] == 0
    assert (data / "splat" / "train_scenes.txt").read_text() == "scene0000_00\n"  # not val's
    trained = json.loads((checkout / "reports" / "train_splat" / "metrics.json").read_text())
    assert trained["train_scenes"] == 1
    assert "Table 1" in (checkout / "reports" / "tables.md").read_text()
    assert sh(["git", "status", "--porcelain", "--", "user"], checkout) == ""
    assert_up_to_date(checkout)
    assert "is now" in sh(["splattalk", "profile", "demo"], checkout)
    assert sh(["git", "status", "--porcelain", "--", "params.yaml", "user"], checkout) == ""
