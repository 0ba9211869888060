"""Profiles: complete params files, switched by `splattalk profile NAME`; the roots a real
profile reads are checked by the disabled demo stages, naming the missing param."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import yaml
from profile_sections import load_sections
from typer.testing import CliRunner

from pipeline.artifacts.user_data import MODEL_KEYS, ROOTS
from pipeline.cli import app, check_params_file

ROOT = Path(__file__).resolve().parents[1]
PROFILES = ROOT / "profiles"
runner = CliRunner()


def test_params_yaml_is_the_demo_profile_byte_for_byte():
    assert (ROOT / "params.yaml").read_bytes() == (PROFILES / "demo.yaml").read_bytes()


@pytest.mark.parametrize("name", ["demo", "learn", "paper", "paper-0.5b"])
def test_every_profile_is_a_complete_valid_params_file(name: str):
    check_params_file(PROFILES / f"{name}.yaml")  # what `splattalk profile` checks
    loaded = load_sections(PROFILES / f"{name}.yaml")
    roots = loaded["DataRoots"]
    if name in ("demo", "learn"):  # synthetic rooms
        assert loaded["synth"].enabled
        assert roots.scenes_root.startswith("data/synth/")
    else:  # a real profile: the user's folders, the demo stages off, the paper's sizes
        assert not loaded["synth"].enabled
        assert not roots.scenes_root.startswith("data/synth")
        assert loaded["sample_frames"].count == 100
        assert (loaded["sample_frames"].splat_height, loaded["sample_frames"].splat_width) == (
            32, 32,
        )  # fmt: skip
        assert loaded["train_ae"].encoder_dims[-1] == 256
        assert loaded["select_tokens"].n_blocks == 44
        assert loaded["answer"].instructions == {} and loaded["answer"].max_new_tokens == 1024
        assert loaded["lora"].enabled is False
        assert loaded["extract_tokens"].model == loaded["answer"].model
    data = yaml.safe_load((PROFILES / f"{name}.yaml").read_text())
    demo = yaml.safe_load((PROFILES / "demo.yaml").read_text())
    assert set(demo) == set(data)
    for section, values in demo.items():  # every key a stage's params list names is present
        if isinstance(values, dict) and data[section].get("enabled", True):
            assert set(values) == set(data[section]), section


def test_the_paper_profiles_use_the_released_modes_and_protocol():
    paper = yaml.safe_load((PROFILES / "paper.yaml").read_text())
    assert paper["train_splat"]["model"]["mode"] == "released"
    assert paper["train_splat"]["cycle_momentum"] is False
    assert paper["train_splat"]["view_sampler"] == "released"
    # the released checkpoint: step 44,700 of the released 300,001-step one-cycle schedule
    splat = paper["train_splat"]
    assert (splat["steps"], splat["schedule_steps"]) == (44700, 300001)
    assert paper["train_ae"]["loss"] == "released"
    assert paper["select_tokens"]["entropy_precision"] == "released"
    assert paper["answer"]["postprocess"] == "released"
    assert "7b" in paper["answer"]["model"]
    small = yaml.safe_load((PROFILES / "paper-0.5b.yaml").read_text())
    assert "0.5b" in small["answer"]["model"] and small["train_splat"] == paper["train_splat"]
    assert small["train_ae"]["loss"] == "released"


def _checkout(tmp_path: Path) -> Path:
    shutil.copytree(PROFILES, tmp_path / "profiles")
    shutil.copy(ROOT / "params.yaml", tmp_path / "params.yaml")
    return tmp_path


def _profile(repo: Path, *args: str):
    return runner.invoke(
        app, ["profile", *args, "--profiles", str(repo / "profiles"),
              "--params", str(repo / "params.yaml")],
    )  # fmt: skip


def test_switching_to_paper_and_back_restores_params_yaml(tmp_path: Path):
    repo = _checkout(tmp_path)
    committed = (repo / "params.yaml").read_bytes()
    to_paper = _profile(repo, "paper")
    assert to_paper.exit_code == 0, to_paper.output
    assert to_paper.output == (
        f"profile: {repo}/params.yaml is now {repo}/profiles/paper.yaml "
        f"(was {repo}/profiles/demo.yaml)\n"
    )
    assert (repo / "params.yaml").read_bytes() == (repo / "profiles" / "paper.yaml").read_bytes()
    back = _profile(repo, "demo")
    assert back.exit_code == 0 and (repo / "params.yaml").read_bytes() == committed
    again = _profile(repo, "demo")
    assert again.exit_code == 0 and "already" in again.output
    assert sorted(p.name for p in repo.iterdir()) == ["params.yaml", "profiles"]


def test_local_edits_are_kept_unless_forced_and_then_backed_up(tmp_path: Path):
    repo = _checkout(tmp_path)
    edited = (repo / "params.yaml").read_text().replace("count: 16", "count: 8")
    (repo / "params.yaml").write_text(edited)
    refused = _profile(repo, "paper")
    assert refused.exit_code == 2
    assert "has edits that are in no profile" in refused.output and "--force" in refused.output
    assert (repo / "params.yaml").read_text() == edited
    forced = _profile(repo, "paper", "--force")
    assert forced.exit_code == 0 and "params.yaml.bak1" in forced.output
    assert (repo / "params.yaml.bak1").read_text() == edited
    assert (repo / "params.yaml").read_bytes() == (repo / "profiles" / "paper.yaml").read_bytes()


def test_forcing_twice_keeps_both_edits_in_numbered_backups(tmp_path: Path):
    """A backup is never overwritten: the second goes to the next number."""
    repo = _checkout(tmp_path)
    params = repo / "params.yaml"
    first = params.read_text().replace("count: 16", "count: 8")
    params.write_text(first)
    one = _profile(repo, "paper", "--force")
    assert one.output == (
        f"profile: {params} is now {repo}/profiles/paper.yaml; its edits kept in {params}.bak1\n"
    )
    second = params.read_text().replace("count: 100", "count: 50")
    params.write_text(second)
    two = _profile(repo, "demo", "--force")
    assert two.output == (
        f"profile: {params} is now {repo}/profiles/demo.yaml; its edits kept in {params}.bak2\n"
    )
    assert (repo / "params.yaml.bak1").read_text() == first
    assert (repo / "params.yaml.bak2").read_text() == second
    assert params.read_bytes() == (repo / "profiles" / "demo.yaml").read_bytes()


def _dvc_layout(params: Path, **changes: object) -> None:
    """Rewrite params file `params` as `dvc exp run -S section.key=value` leaves it: the values
    dumped again (no comments, another quoting and layout), with `changes` ('section.key')."""
    values = yaml.safe_load(params.read_text())
    for key, value in changes.items():
        section, name = key.split(".")
        values[section][name] = value
    params.write_text(yaml.safe_dump(values, sort_keys=False))


def test_a_profile_in_dvcs_layout_is_restored_without_force(tmp_path: Path):
    repo = _checkout(tmp_path)
    params = repo / "params.yaml"
    _dvc_layout(params)
    assert params.read_bytes() != (repo / "profiles" / "demo.yaml").read_bytes()
    restored = _profile(repo, "demo")
    assert restored.exit_code == 0, restored.output
    assert restored.output == (
        f"profile: {params} is now {repo}/profiles/demo.yaml (the same values: its layout and "
        "comments restored)\n"
    )
    assert params.read_bytes() == (repo / "profiles" / "demo.yaml").read_bytes()
    _dvc_layout(params)
    switched = _profile(repo, "paper")  # no value is lost: no --force, no backup
    assert switched.exit_code == 0 and f"(was {repo}/profiles/demo.yaml)" in switched.output
    assert sorted(p.name for p in repo.iterdir()) == ["params.yaml", "profiles"]


def test_a_changed_value_in_dvcs_layout_still_needs_force(tmp_path: Path):
    repo = _checkout(tmp_path)
    params = repo / "params.yaml"
    _dvc_layout(params, **{"sample_frames.count": 8})
    edited = params.read_bytes()
    refused = _profile(repo, "demo")
    assert refused.exit_code == 2 and "Traceback" not in refused.output
    assert refused.stderr.splitlines() == [
        f"splattalk profile: error: {params}: has edits that are in no profile (save them as "
        f"{repo}/profiles/<name>.yaml, or pass --force to replace it, keeping a backup)"
    ]
    assert params.read_bytes() == edited
    assert sorted(p.name for p in repo.iterdir()) == ["params.yaml", "profiles"]
    forced = _profile(repo, "demo", "--force")
    assert forced.exit_code == 0 and (repo / "params.yaml.bak1").read_bytes() == edited


def test_an_unknown_profile_lists_the_known_ones(tmp_path: Path):
    result = _profile(_checkout(tmp_path), "papr")
    assert result.exit_code == 2
    assert "no such profile (profiles: demo, learn, paper, paper-0.5b)" in result.output


def _paper_params(tmp_path: Path, **values: str) -> Path:
    """The paper profile with its roots and model dirs pointing under `tmp_path`, made real
    (except those named in `values`, set to the given missing paths)."""
    data = yaml.safe_load((PROFILES / "paper.yaml").read_text())
    for key in ROOTS:
        data[key] = str(tmp_path / key)
        (tmp_path / key).mkdir()
    model = tmp_path / "model"
    model.mkdir()
    (model / "config.json").write_text("{}")
    for key in MODEL_KEYS:
        section, name = key.split(".")
        data[section][name] = str(model)
    for key, value in values.items():
        section, _, name = key.partition("__")
        if name:
            data[section][name] = value
        else:
            data[section] = value
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.parametrize("root", sorted(ROOTS))
def test_disabled_synth_names_a_missing_root(tmp_path: Path, root: str):
    params = _paper_params(tmp_path, **{root: "/nowhere/at/all"})
    out = tmp_path / "synth"
    result = runner.invoke(app, ["synth", "--params", str(params), "--out", str(out)])
    assert result.exit_code == 2
    assert result.output == (
        f"splattalk synth: error: {params}: {root}: no folder /nowhere/at/all ({ROOTS[root]})\n"
    )
    assert not out.exists()


def test_disabled_synth_with_the_roots_there_writes_only_the_marker(tmp_path: Path):
    params = _paper_params(tmp_path)
    out = tmp_path / "synth"
    result = runner.invoke(app, ["synth", "--params", str(params), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert [p.name for p in out.iterdir()] == ["disabled.json"]
    assert sorted(p.name for p in (tmp_path / "scenes_root").iterdir()) == []


@pytest.mark.parametrize("key", MODEL_KEYS)
def test_disabled_synth_names_a_missing_model_dir(tmp_path: Path, key: str):
    section, name = key.split(".")
    params = _paper_params(tmp_path, **{f"{section}__{name}": "data/models/absent"})
    out = tmp_path / "synth"
    result = runner.invoke(app, ["synth", "--params", str(params), "--out", str(out)])
    assert result.exit_code == 2
    assert result.output == (
        f"splattalk synth: error: {params}: {key}: no model directory "
        "data/models/absent (a local copy with config.json)\n"
    )
    assert not out.exists()
