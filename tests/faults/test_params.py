"""Faults in params files and options: each is one stderr line naming the file actually read
(or the option), the line and the key, exit status 2, no traceback and the working directory
byte for byte as it was (no output folder created, params.yaml and every folder untouched).

The params file is `other.yaml` next to a valid `params.yaml` in the working directory, so a
message that names `params.yaml` is caught. The commands get real inputs where they are cheap
(a scene for sample-frames), so without the check they would have written output. The faults
of `splattalk profile` run in the same directory, with a copy of the project's profiles.
"""

from __future__ import annotations

import ast
import importlib
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from scannet_factory import make_scene
from typer.testing import CliRunner

from pipeline.cli import app, check_params_file, params_classes
from pipeline.core.distributed import resolve_device
from pipeline.core.errors import InputError
from pipeline.core.params import (
    SECTIONS,
    TOP_LEVEL_KEYS,
    field_specs,
    from_mapping,
    load_section,
    shown,
)
from pipeline.stages import sample_frames

runner = CliRunner()
REPO = Path(__file__).resolve().parents[2]
SEED_RANGE = "an integer >= 0 and <= 4294967295"
SAMPLERS = "one of entropy, fps, random, density, frames"
# A valid params file: every section, each on its defaults (`{}`) but sample_frames' two frames.
VALID = "".join(f"{s}: {{}}\n" for s in sorted(SECTIONS - {"sample_frames"}))
VALID += "sample_frames:\n  count: 2\n"
SCENES = "scenes: {}\n"  # the other section sample-frames reads


@pytest.fixture
def workdir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A working directory with a scene, the project's profiles, a valid params.yaml (the
    default file) and nothing else; the tests write their faulty params to other.yaml."""
    make_scene(tmp_path / "scenes" / "scene0000_00", n_frames=20)
    shutil.copytree(REPO / "profiles", tmp_path / "profiles")
    (tmp_path / "params.yaml").write_text(VALID)
    monkeypatch.chdir(tmp_path)
    return tmp_path


def tree(root: Path) -> dict[Path, bytes | None]:
    """Everything under `root`: a file's bytes, None for a folder."""
    return {p.relative_to(root): p.read_bytes() if p.is_file() else None for p in root.rglob("*")}


def fails_with(
    workdir: Path, args: list[str], expected: str, params: str | bytes | None = None
) -> None:
    """Run `splattalk <args>` (with `--params other.yaml` holding `params`, when given): exit
    2, stderr exactly `splattalk <command>: error: <expected>`, nothing changed on disk."""
    if params is not None:
        data = params.encode() if isinstance(params, str) else params
        (workdir / "other.yaml").write_bytes(data)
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
        ('seed: "abc"', f'seed must be {SEED_RANGE}, not "abc"'),
        ("seed: -1", f"seed must be {SEED_RANGE}, not -1"),
        ("cuont: 3", "unknown parameter(s) cuont (line 2; did you mean count?)"),
        ("count: 2\n  sampler: fps", "unknown parameter(s) sampler (line 3)"),  # a top-level key
    ],
)
def test_sample_frames_params(workdir: Path, section: str, expected: str):
    params = f"sample_frames:\n  {section}\n"
    fails_with(workdir, SAMPLE, f"other.yaml [sample_frames]: {expected}", params + SCENES)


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
    fails_with(workdir, SAMPLE, expected, "sample_frames:\n  splat_height: -4\n" + SCENES)


def test_a_params_file_that_is_not_there_is_an_error_not_the_defaults(workdir: Path):
    fails_with(workdir, [*SAMPLE, "--params", "typo.yaml"], "typo.yaml: params file not found")


def test_an_unknown_sampler_in_the_top_level_key(workdir: Path):
    args = ["select-tokens", "--out", "selected"]
    expected = f'other.yaml: sampler must be {SAMPLERS}, not "nope"'
    fails_with(workdir, args, expected, "sampler: nope\nselect_tokens: {}\n")
    fails_with(
        workdir,
        [*args, "--sampler", "kmeans"],
        f'--sampler: sampler must be {SAMPLERS}, not "kmeans"',
    )


def test_evaluate_and_ablate_check_the_sampler_too(workdir: Path):
    expected = f"other.yaml: sampler must be {SAMPLERS}, not 3"
    fails_with(workdir, ["evaluate", "--metrics", "m"], expected, "sampler: 3\nanswer: {}\n")
    fails_with(workdir, ["ablate", "--markdown", "a.md"], expected, "sampler: 3\nablate: {}\n")


@pytest.mark.parametrize(
    ("section", "expected"),
    [
        ("model:\n    num_views: '4'", 'model.num_views must be an integer >= 2, not "4"'),
        (
            "model:\n    cv_channels: [16, 16]",
            "model.cv_channels must be a list of integers, each >= 1, of length 4, not [16, 16]",
        ),
        ("model:\n    pretrained: 1", "model.pretrained must be true or false, not 1"),
        (
            "model:\n    backbonne: x",
            "unknown parameter(s) model.backbonne (line 3; did you mean model.backbone?)",
        ),
        ("near: 0.5", "unknown parameter(s) near (line 2)"),  # a key of train_splat.model
        ("model: 3", "model must be a mapping, not 3"),
        ("model:\n    near: 2.0\n    far: 1.0", "model.far must be > near (2), not 1"),
        ("loss:\n    lpips: -0.1", "loss.lpips must be a number >= 0, not -0.1"),
        ("lpips_net: squeeze", 'lpips_net must be one of alex, vgg, not "squeeze"'),
        ("steps: 10\n  pct_start: 0.05", "pct_start * (steps + 1) must exceed 1, not 0.55"),
        (
            "steps: 10\n  schedule_steps: 10\n  pct_start: 0.05",
            "pct_start * (schedule_steps + 1) must exceed 1, not 0.55",
        ),
        (
            "steps: 10\n  schedule_steps: 5\n  pct_start: 0.5",
            "schedule_steps must be >= steps (10), not 5",
        ),
        ("schedule_steps: 0", "schedule_steps must be an integer or null >= 1, not 0"),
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
        (TRAIN_AE, "train_ae", "loss: paper", 'loss must be one of ours, released, not "paper"'),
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


@pytest.mark.parametrize("command", ["answer", "train-ae", "train-splat"])
@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ("timeout_s: 0", "timeout_s must be a number > 0, not 0"),
        ("timeout_s: .nan", "timeout_s must be a number > 0, not NaN"),
        ("launcher: torchrun 'x", "launcher must split as a shell command (shlex), not "
         '"torchrun \'x"'),
        ("lanucher: torchrun", "unknown parameter(s) lanucher (line 9; did you mean launcher?)"),
    ],
)
def test_distributed_params(workdir: Path, command: str, body: str, expected: str):
    """Checked by every command that starts a process group, before it runs."""
    params = "answer: {}\nlora: {}\ntrain_ae: {}\ntrain_splat: {}\nreleased: {}\n"
    params += f"import_checkpoint: {{}}\n{SCENES}distributed:\n  {body}\n"
    fails_with(workdir, [command], f"other.yaml [distributed]: {expected}", params)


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
    (workdir / "other.yaml").write_text("sample_frames:\n  count: 16.5\n" + SCENES)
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

    path = REPO / "params.yaml"
    check_params_file(path)
    sections, _ = params_classes()
    loaded = {name: load_section(cls, name, path) for name, cls in sections.items()}
    assert loaded["train_splat"].model.cv_channels == (16, 16, 32, 32)  # nested, as written
    assert loaded["sample_frames"].count == 16
    assert read_sampler(path) == "entropy"


def _cli_reads() -> tuple[set[str], set[str]]:
    """(the sections pipeline/cli.py reads with `load_section`, the top-level keys it reads
    with `load_top_level` or `read_sampler`), found in its source."""
    tree_ = ast.parse((REPO / "pipeline" / "cli.py").read_text())
    imported = {
        alias.asname or alias.name: node.module
        for node in ast.walk(tree_)
        if isinstance(node, ast.ImportFrom) and node.module
        for alias in node.names
    }
    sections, classes = set(), set()
    for node in ast.walk(tree_):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            if node.func.id == "load_section":
                sections.add(ast.literal_eval(node.args[1]))
            elif node.func.id == "load_top_level":
                name = node.args[0].id
                classes.add(getattr(importlib.import_module(imported[name]), name))
            elif node.func.id == "read_sampler":
                from pipeline.artifacts.selected import SamplerParam

                classes.add(SamplerParam)
    return sections, {key for cls in classes for key in field_specs(cls)}


def test_the_known_top_level_names_are_what_the_cli_reads():
    """`SECTIONS` and `TOP_LEVEL_KEYS` (what a params file may hold) are the sections and
    top-level keys the commands read, and what `splattalk profile` checks a profile with."""
    sections, keys = _cli_reads()
    assert sections == SECTIONS
    assert keys == TOP_LEVEL_KEYS
    classes, top_level = params_classes()
    assert set(classes) == SECTIONS
    assert {key for cls in top_level for key in field_specs(cls)} == TOP_LEVEL_KEYS


def test_without_any_params_file_the_commands_run_on_the_defaults(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
):
    monkeypatch.chdir(tmp_path)
    assert load_section(sample_frames.SampleFramesParams, "sample_frames").count == 100


def test_an_explicit_empty_section_gives_the_defaults(workdir: Path):
    (workdir / "other.yaml").write_text("sample_frames: {}\n" + SCENES)
    params = load_section(sample_frames.SampleFramesParams, "sample_frames", Path("other.yaml"))
    assert params == sample_frames.SampleFramesParams()


UNKNOWN = "other.yaml: unknown section(s) or top-level key(s)"


@pytest.mark.parametrize(
    ("params", "expected"),
    [
        (  # a misspelt section
            f"{SCENES}select_token:\n  n_blocks: 2\n",
            f"{UNKNOWN} select_token (line 2; did you mean select_tokens?)",
        ),
        (f"{SCENES}gpu:\n  count: 1\n", f"{UNKNOWN} gpu (line 2)"),  # an unknown section
        (f"{SCENES}count: 2\nsample_frames: {{}}\n", f"{UNKNOWN} count (line 2)"),  # moved up
        (f"{SCENES}sample_frames: {{}}\nseed: 0\n", f"{UNKNOWN} seed (line 3)"),
        ('"a\\nb": 1\n', f'{UNKNOWN} "a\\nb" (line 1)'),  # still one line
    ],
)
def test_an_unknown_top_level_name_is_refused(workdir: Path, params: str, expected: str):
    fails_with(workdir, SAMPLE, expected, params)


@pytest.mark.parametrize(
    ("value", "shown_as"), [("", "null"), (" []", "[]"), (" 0", "0"), (" x", '"x"')]
)
def test_a_section_that_is_not_a_mapping_is_refused(workdir: Path, value: str, shown_as: str):
    expected = f"other.yaml: section 'sample_frames' (line 2) must be a mapping, not {shown_as}"
    fails_with(workdir, SAMPLE, expected, f"{SCENES}sample_frames:{value}\n")


def test_a_section_the_command_reads_must_be_there(workdir: Path):
    expected = "other.yaml: section 'scenes' is missing (`scenes: {}` gives its defaults)"
    index = ["index-scans", "--scenes-root", "scenes", "--out", "scans.json"]
    fails_with(workdir, index, expected, "sample_frames:\n  count: 2\n")
    expected = "other.yaml: section 'select_tokens' is missing (`select_tokens: {}` gives its "
    fails_with(workdir, ["select-tokens", "--out", "s"], expected + "defaults)", "sampler: fps\n")


@pytest.mark.parametrize(
    ("params", "expected"),
    [
        (  # top level
            "sample_frames:\n  count: 2\nscenes: {}\nsample_frames:\n  count: 3\n",
            "line 4, column 1: duplicate key sample_frames (first at line 1)",
        ),
        (  # in a section
            f"{SCENES}sample_frames:\n  count: 2\n  seed: 1\n  count: 3\n",
            "line 5, column 3: duplicate key count (first at line 3)",
        ),
        (  # in a nested section, on one line
            "train_splat:\n  model: {near: 0.5, far: 9.0, near: 1.0}\n",
            "line 2, column 32: duplicate key near (first at line 2)",
        ),
    ],
)
def test_a_duplicate_key_is_refused_at_any_level(workdir: Path, params: str, expected: str):
    command = SAMPLE if "sample_frames" in params else ["train-splat", "--out", "splat"]
    fails_with(workdir, command, f"other.yaml: {expected}", params)


@pytest.mark.parametrize(
    ("params", "expected"),
    [
        (
            f"{SCENES}sample_frames:\n  count: [2\n",
            "line 4, column 1: not valid YAML: expected ',' or ']', but got '<stream end>'",
        ),
        (
            f"{SCENES}sample_frames:\n count: 2\n  seed: 1\n",
            "line 4, column 7: not valid YAML: mapping values are not allowed here",
        ),
        (
            f"{SCENES}sample_frames:\n  count: 2\x07\n",
            "line 3: not valid YAML: special characters are not allowed (character #x0007)",
        ),
        (
            f"{SCENES}sample_frames: {{<<: {{count: 2}}}}\n",
            "line 2, column 17: merge keys (<<) are not allowed in a params file",
        ),
        ("- sample_frames\n", "expected a mapping of stage sections at the top level"),
    ],
)
def test_a_yaml_error_gives_its_line_and_column(workdir: Path, params: str, expected: str):
    fails_with(workdir, SAMPLE, f"other.yaml: {expected}", params)


def test_a_file_that_is_not_utf8_is_one_line(workdir: Path):
    params = f"{SCENES}sample_frames:\n  count: 2  # caf\xe9\n".encode("latin-1")
    fails_with(workdir, SAMPLE, "other.yaml: line 3: not UTF-8 text (byte 0xe9)", params)


def test_a_utf8_bom_is_dropped(workdir: Path):
    (workdir / "other.yaml").write_bytes(b"\xef\xbb\xbf" + VALID.encode())
    result = runner.invoke(app, [*SAMPLE, "--params", "other.yaml"])
    assert result.exit_code == 0, result.output
    assert (workdir / "views" / "scene0000_00.zarr").is_dir()


# "Billion laughs": nine levels of nine aliases, 9^9 strings were it expanded.
BOMB = "\n".join(
    ['a0: &a0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    + [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, 9)]
    + ["sample_frames:", "  count: *a8", SCENES]
)


def test_an_alias_bomb_is_refused_at_once(workdir: Path):
    """Anchors and aliases are refused before anything is expanded; a subprocess with a
    timeout, so a hang fails the test instead of stalling it."""
    (workdir / "other.yaml").write_text(BOMB)
    args = [sys.executable, "-m", "pipeline.cli", *SAMPLE, "--params", "other.yaml"]
    env = os.environ | {"PYTHONPATH": str(REPO)}
    before = tree(workdir)
    done = subprocess.run(args, capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 2
    assert done.stderr.splitlines() == [
        "splattalk sample-frames: error: other.yaml: line 1, column 5: anchors and aliases "
        "(&, *) are not allowed in a params file"
    ]
    assert tree(workdir) == before
    fails_with(workdir, SAMPLE, "other.yaml: line 1, column 1: anchors and aliases (&, *) are "
               "not allowed in a params file", "*undefined\n")  # fmt: skip


def test_a_huge_value_is_shown_cut_without_being_serialised_whole():
    """A structure of 9^9 shared strings (what a bomb expands to) is shown in a moment."""
    bomb: object = "lol"
    for _ in range(9):
        bomb = [bomb] * 9
    start = time.monotonic()
    text = shown(bomb)
    assert text.startswith('[[[[[[[[["lol", "lol"') and text.endswith("...") and len(text) == 60
    with pytest.raises(InputError, match=r"count must be an integer >= 1, not \[\[\["):
        from_mapping(sample_frames.SampleFramesParams, {"count": bomb}, "p")
    assert time.monotonic() - start < 1.0


PROFILE = ["profile", "demo"]


def test_a_profile_with_an_invalid_value_is_not_written(workdir: Path):
    demo = (workdir / "profiles" / "demo.yaml").read_text()
    (workdir / "profiles" / "bad.yaml").write_text(demo.replace("  count: 16", "  count: 0"))
    expected = "profiles/bad.yaml [sample_frames]: count must be an integer >= 1, not 0"
    fails_with(workdir, ["profile", "bad", "--force"], expected)


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        (
            "\nscore:",
            "\nscor:",
            "unknown section(s) or top-level key(s) scor (line {line}; did you mean score?)",
        ),
        (
            "\nablate:",
            "\nunused: 1\nablate:",
            "unknown section(s) or top-level key(s) unused (line {line})",
        ),
        (
            "encode_targets:\n  batch_frames: 16  # frames per forward pass\n"
            "  decode_workers: 2  # threads decoding the scan's frames per process",
            "",
            "section 'encode_targets' is missing (`encode_targets: {}` gives its defaults)",
        ),
    ],
)
def test_a_profile_that_is_not_a_whole_params_file_is_not_written(
    workdir: Path, old: str, new: str, expected: str
):
    demo = (workdir / "profiles" / "demo.yaml").read_text()
    line = demo[: demo.index(old)].count("\n") + 2  # of the line after `old`'s first newline
    (workdir / "profiles" / "bad.yaml").write_text(demo.replace(old, new))
    expected = f"profiles/bad.yaml: {expected.replace('{line}', str(line))}"
    fails_with(workdir, ["profile", "bad", "--force"], expected)


@pytest.mark.parametrize("name", ["../dvc", "a/b", "/etc/passwd", ".hidden", "a..b", ""])
def test_a_profile_name_is_a_plain_name(workdir: Path, name: str):
    (workdir / "dvc.yaml").write_text("stages: {}\n")  # what `../dvc` would name
    expected = (
        f"NAME: {shown(name)} is not a profile name (a letter or digit, then letters, digits, "
        "'_', '.' or '-'; no '..')"
    )
    fails_with(workdir, ["profile", name, "--profiles", "profiles/."], expected)


@pytest.mark.parametrize("inside", [[], ["keep.txt"]])
def test_a_folder_as_the_params_file_is_refused_and_left_alone(workdir: Path, inside: list[str]):
    folder = workdir / "folder"
    folder.mkdir()
    for name in inside:
        (folder / name).write_text("the user's")
    expected = "folder: is a folder, not a params file; it is left as it is"
    fails_with(workdir, [*PROFILE, "--params", "folder", "--force"], expected)


@pytest.mark.parametrize("content", [b"sample_frames: [\n", b"\xff\xfe", b"just text\n"])
def test_a_params_file_that_is_in_no_profile_needs_force(workdir: Path, content: bytes):
    (workdir / "params.yaml").write_bytes(content)
    expected = (
        "params.yaml: has edits that are in no profile (save them as profiles/<name>.yaml, or "
        "pass --force to replace it, keeping a backup)"
    )
    fails_with(workdir, PROFILE, expected)
