"""Faults in params and options: each is one stderr line naming the file actually read (or the
option) and the key, exit status 2, no traceback and no output folder created.

The params file is `other.yaml` next to a valid `params.yaml` in the working directory, so a
message that names `params.yaml` is caught. The commands get real inputs where they are cheap
(a scene for sample-frames), so without the check they would have written output.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from scannet_factory import make_scene
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.core.distributed import resolve_device
from pipeline.core.errors import InputError
from pipeline.core.params import load_section
from pipeline.stages import sample_frames

runner = CliRunner()
REPO = Path(__file__).resolve().parents[2]
SEED_RANGE = "an integer >= 0 and <= 4294967295"
SAMPLERS = "one of entropy, fps, random, density, frames"


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A working directory with a scene, a valid params.yaml (the default file) and nothing
    else; the tests write their faulty params to other.yaml."""
    make_scene(tmp_path / "scenes" / "scene0000_00", n_frames=20)
    (tmp_path / "params.yaml").write_text("sample_frames:\n  count: 2\n")
    monkeypatch.chdir(tmp_path)
    return tmp_path


def tree(root: Path) -> set[Path]:
    return {p.relative_to(root) for p in root.rglob("*")}


def fails_with(workdir: Path, args: list[str], expected: str, params: str | None = None) -> None:
    """Run `splattalk <args>` (with `--params other.yaml` holding `params`, when given): exit
    2, stderr exactly `splattalk <command>: error: <expected>`, nothing new on disk."""
    if params is not None:
        (workdir / "other.yaml").write_text(params)
        args = [*args, "--params", "other.yaml"]
    before = tree(workdir)
    result = runner.invoke(app, args)
    assert result.exit_code == 2, (result.output, result.exception)
    assert isinstance(result.exception, SystemExit)  # not an exception escaping the command
    assert result.stderr.splitlines() == [f"splattalk {args[0]}: error: {expected}"]
    assert "Traceback" not in result.output
    assert tree(workdir) == before


SAMPLE = ["sample-frames", "--scenes-root", "scenes", "--out", "views"]


@pytest.mark.parametrize(
    ("section", "expected"),
    [
        ("count: 16.5", "count must be an integer >= 1, not 16.5"),
        ("count: true", "count must be an integer >= 1, not true"),
        ('count: "16"', 'count must be an integer >= 1, not "16"'),
        ("count: 0", "count must be an integer >= 1, not 0"),
        ("splat_height: 0", "splat_height must be an integer >= 1, not 0"),
        ("vlm_size: 0", "vlm_size must be an integer >= 1, not 0"),
        ('seed: "abc"', f'seed must be {SEED_RANGE}, not "abc"'),
        ("seed: -1", f"seed must be {SEED_RANGE}, not -1"),
        ("cuont: 3", "unknown parameter(s) cuont"),
    ],
)
def test_sample_frames_params(workdir: Path, section: str, expected: str):
    params = f"sample_frames:\n  {section}\n"
    fails_with(workdir, SAMPLE, f"other.yaml [sample_frames]: {expected}", params)


@pytest.mark.parametrize(
    ("seed", "expected"),
    [("-1", "-1"), ("abc", '"abc"'), ("1.5", "1.5"), ("4294967296", "4294967296")],
)
def test_seed_option_is_checked_like_the_file(workdir: Path, seed: str, expected: str):
    message = f"--seed: seed must be {SEED_RANGE}, not {expected}"
    fails_with(workdir, [*SAMPLE, "--seed", seed], message)


def test_a_good_seed_option_overrides_the_file(workdir: Path):
    result = runner.invoke(app, [*SAMPLE, "--seed", "7"])
    assert result.exit_code == 0, result.output
    assert (workdir / "views" / "scene0000_00.zarr").is_dir()


@pytest.mark.parametrize(
    ("section", "expected"),
    [
        ("level: 99", "level must be an integer >= 0 and <= 22, not 99"),
        ("level: -1", "level must be an integer >= 0 and <= 22, not -1"),
        ("codec: blosc-lz4\n  level: 12", "level must be <= 9 with blosc-lz4, not 12"),
        ("codec: gzip", 'codec must be one of none, zstd, blosc-zstd, blosc-lz4, not "gzip"'),
        ("batch_size: 0", "batch_size must be an integer >= 1, not 0"),
        ("dtype: fp8", 'dtype must be one of auto, float32, bfloat16, float16, not "fp8"'),
        ("revision: 3", "revision must be a string or null, not 3"),
    ],
)
def test_extract_tokens_params(workdir: Path, section: str, expected: str):
    args = ["extract-tokens", "--views", "views", "--out", "tokens"]
    params = f"extract_tokens:\n  {section}\n"
    fails_with(workdir, args, f"other.yaml [extract_tokens]: {expected}", params)


def test_the_error_names_the_file_read_not_params_yaml(workdir: Path):
    (workdir / "params.yaml").write_text("sample_frames:\n  splat_width: 0\n")  # not read
    expected = "other.yaml [sample_frames]: splat_height must be an integer >= 1, not -4"
    fails_with(workdir, SAMPLE, expected, "sample_frames:\n  splat_height: -4\n")


def test_a_params_file_that_is_not_there_is_an_error_not_the_defaults(workdir: Path):
    fails_with(workdir, [*SAMPLE, "--params", "typo.yaml"], "typo.yaml: params file not found")


def test_an_unknown_sampler_in_the_top_level_key(workdir: Path):
    args = ["select-tokens", "--out", "selected"]
    fails_with(
        workdir, args, f'other.yaml: sampler must be {SAMPLERS}, not "nope"', "sampler: nope\n"
    )
    fails_with(
        workdir,
        [*args, "--sampler", "kmeans"],
        f'--sampler: sampler must be {SAMPLERS}, not "kmeans"',
    )


def test_evaluate_and_ablate_check_the_sampler_too(workdir: Path):
    expected = f"other.yaml: sampler must be {SAMPLERS}, not 3"
    fails_with(workdir, ["evaluate", "--metrics", "metrics"], expected, "sampler: 3\n")
    fails_with(workdir, ["ablate", "--markdown", "ablations.md"], expected, "sampler: 3\n")


@pytest.mark.parametrize(
    ("section", "expected"),
    [
        ("model:\n    num_views: '4'", 'model.num_views must be an integer >= 2, not "4"'),
        (
            "model:\n    cv_channels: [16, 16]",
            "model.cv_channels must be a list of integers, each >= 1, of length 4, not [16, 16]",
        ),
        ("model:\n    pretrained: 1", "model.pretrained must be true or false, not 1"),
        ("model:\n    backbonne: x", "unknown parameter(s) model.backbonne"),
        ("model: 3", "model must be a mapping, not 3"),
        ("model:\n    near: 2.0\n    far: 1.0", "model.far must be > near (2), not 1"),
        ("loss:\n    lpips: -0.1", "loss.lpips must be a number >= 0, not -0.1"),
        ("lpips_net: squeeze", 'lpips_net must be one of alex, vgg, not "squeeze"'),
        ("steps: 10\n  pct_start: 0.05", "pct_start * (steps + 1) must exceed 1, not 0.55"),
        ("lr: .nan", "lr must be a number > 0, not NaN"),
    ],
)
def test_train_splat_params_and_its_nested_sections(workdir: Path, section: str, expected: str):
    args = ["train-splat", "--out", "splat", "--checkpoints", "ckpt", "--live", "live"]
    params = f"train_splat:\n  {section}\n"
    fails_with(workdir, args, f"other.yaml [train_splat]: {expected}", params)


TRAIN_AE = ["train-ae", "--out", "ae", "--live", "live"]
ANSWER = ["answer", "--out", "answers"]
DATASETS = "datasets must be a list of strings, each one of scanqa, sqa3d, msqa, with at least"


@pytest.mark.parametrize(
    ("command", "section", "body", "expected"),
    [
        (
            TRAIN_AE,
            "train_ae",
            "encoder_dims: [128, '64']",
            "encoder_dims must be a list of integers, each >= 1, with at least 1 item(s), "
            'not [128, "64"]',
        ),
        (
            TRAIN_AE,
            "train_ae",
            "heldout_fraction: 1",
            "heldout_fraction must be a number > 0 and < 1, not 1",
        ),
        (ANSWER, "answer", "datasets: [scanqa, x]", f'{DATASETS} 1 item(s), not ["scanqa", "x"]'),
        (ANSWER, "answer", "datasets: []", f"{DATASETS} 1 item(s), not []"),
        (
            ANSWER,
            "answer",
            "files: {scanqa: [1]}",
            'files must be a mapping of lists of strings, not {"scanqa": [1]}',
        ),
        (
            ["finetune", "--out", "lora"],
            "lora",
            "schedule: linear",
            'schedule must be one of cosine, constant, not "linear"',
        ),
        (
            ["synth", "--out", "s"],
            "synth",
            "objects_min: 5\n  objects_max: 3",
            "objects_min must be <= objects_max (3), not 5",
        ),
        (
            ["make-tiny-vlm", "--out", "vlm"],
            "make_tiny_vlm",
            "image_size: 224",
            "image_size // patch_size must be 27 (the 27x27 grid), not 224 // 14 = 16",
        ),
        (
            ["export-gaussians", "--out", "g", "--previews", "pv"],
            "export_gaussians",
            "preview_scale: 0",
            "preview_scale must be an integer >= 1, not 0",
        ),
        (
            ["export-gaussians", "--out", "g", "--previews", "pv"],
            "export_gaussians",
            "fusion_rel_threshold: -0.1",
            "fusion_rel_threshold must be a number or null >= 0, not -0.1",
        ),
        (
            ["encode-targets", "--out", "targets"],
            "encode_targets",
            "batch_frames: 2.0",
            "batch_frames must be an integer >= 1, not 2.0",
        ),
    ],
)
def test_every_section_is_checked(
    workdir: Path, command: list[str], section: str, body: str, expected: str
):
    params = f"{section}:\n  {body}\n"
    fails_with(workdir, command, f"other.yaml [{section}]: {expected}", params)


def test_score_options_are_checked_like_the_file(workdir: Path):
    (workdir / "p.jsonl").write_text('{"question_id": "q", "prediction": "a"}\n')
    (workdir / "a.json").write_text("[]")
    args = ["score", "--dataset", "scanqa", "--predictions", "p.jsonl"]
    args += ["--annotations", "a.json", "--out", "m.json"]
    expected = 'protocol must be one of leo, chatscene, scanqa, not "{}"'
    fails_with(workdir, [*args, "--protocol", "nope"], "--protocol: " + expected.format("nope"))
    params = "score:\n  protocol: bleu\n"
    fails_with(workdir, args, "other.yaml [score]: " + expected.format("bleu"), params)


@pytest.mark.parametrize(
    ("device", "expected"),
    [
        ("bogus", 'must be auto, cpu, cuda or cuda:N, not "bogus"'),
        ("cuda:x", 'must be auto, cpu, cuda or cuda:N, not "cuda:x"'),
        ("cuda", "cuda was asked for but no CUDA device is available"),
        ("cuda:0", "cuda:0 was asked for but no CUDA device is available"),
    ],
)
def test_device(workdir: Path, device: str, expected: str):
    if torch.cuda.is_available() and "was asked for" in expected:
        pytest.skip("this machine has a GPU")
    args = ["extract-tokens", "--views", "views", "--out", "tokens", "--device", device]
    fails_with(workdir, args, f"--device: {expected}")


def test_a_cuda_index_past_the_gpus_is_an_error(monkeypatch: pytest.MonkeyPatch):
    """`cuda:N` is checked against the GPUs there are (two pretended here)."""
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    assert resolve_device("cuda") == torch.device("cuda")
    with pytest.raises(InputError) as err:
        resolve_device("cuda:2")
    assert str(err.value) == "--device: cuda:2 was asked for but there are 2 CUDA device(s)"


def test_a_subprocess_prints_one_line_and_exits_2(workdir: Path):
    """The installed entry point, in a fresh interpreter: nothing else reaches stderr."""
    (workdir / "other.yaml").write_text("sample_frames:\n  count: 16.5\n")
    args = [sys.executable, "-m", "pipeline.cli", *SAMPLE, "--params", "other.yaml"]
    env = os.environ | {"PYTHONPATH": str(REPO)}
    done = subprocess.run(args, capture_output=True, text=True, env=env)
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        "splattalk sample-frames: error: other.yaml [sample_frames]: count must be an integer "
        ">= 1, not 16.5"
    ]
    assert not (workdir / "views").exists()


def test_a_direct_run_names_no_file(tmp_path: Path):
    """A stage called from Python checks its params too, and says they were the arguments."""
    make_scene(tmp_path / "scenes" / "scene0000_00", n_frames=20)
    params = sample_frames.SampleFramesParams(count=16.5)  # type: ignore[arg-type]
    with pytest.raises(InputError) as err:
        sample_frames.run(params, tmp_path / "scenes", tmp_path / "views")
    assert str(err.value) == "sample_frames params: count must be an integer >= 1, not 16.5"
    assert not (tmp_path / "views").exists()


def test_the_repository_params_file_passes_its_checks():
    """Every section of the project's params.yaml loads (the limits are not too strict)."""
    from pipeline.artifacts.selected import read_sampler
    from pipeline.metrics.score import ScoreParams
    from pipeline.stages import (
        ablate,
        encode_targets,
        export_gaussians,
        extract_tokens,
        make_tiny_vlm,
        select_tokens,
        synth,
        train_ae,
        train_splat,
    )
    from pipeline.vlm.answerer import AnswerParams
    from pipeline.vlm.lora import LoraParams

    sections = {
        "synth": synth.SynthParams,
        "sample_frames": sample_frames.SampleFramesParams,
        "make_tiny_vlm": make_tiny_vlm.TinyVLMParams,
        "extract_tokens": extract_tokens.ExtractTokensParams,
        "train_ae": train_ae.TrainAEParams,
        "encode_targets": encode_targets.EncodeTargetsParams,
        "score": ScoreParams,
        "export_gaussians": export_gaussians.ExportGaussiansParams,
        "select_tokens": select_tokens.SelectTokensParams,
        "answer": AnswerParams,
        "lora": LoraParams,
        "train_splat": train_splat.TrainSplatParams,
        "ablate": ablate.AblateParams,
    }
    path = REPO / "params.yaml"
    loaded = {name: load_section(cls, name, path) for name, cls in sections.items()}
    assert loaded["train_splat"].model.cv_channels == (16, 16, 32, 32)  # nested, as written
    assert loaded["sample_frames"].count == 16
    assert read_sampler(path) == "entropy"
