"""The scan manifest: content only (built from headers, or an export's file contents), reused
while a scan's stats are unchanged, refused once it changes; and `index-scans`, which writes
it, byte-identical on a rerun and on a copy of the scans."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from cli_harness import error_line, runner
from scannet_factory import export_to_sens, make_scene

from pipeline.artifacts.scan_manifest import (
    build_manifest,
    index_scan,
    read_manifest,
    stats_path,
    write_manifest,
)
from pipeline.cli import app
from pipeline.core.errors import InputError


@pytest.fixture
def scenes(tmp_path: Path) -> Path:
    """scene0001_00 in the export layout, scene0002_00 as a .sens file."""
    root = tmp_path / "scenes"
    make_scene(root / "scene0001_00", n_frames=4)
    export_to_sens(make_scene(tmp_path / "export" / "scene0002_00", n_frames=5), root)
    return root


def folders(root: Path) -> list[Path]:
    return sorted(p for p in root.iterdir() if p.is_dir())


def bump(path: Path, ns: int = 10**9) -> None:
    """Move a file's mtime on without changing a byte."""
    stat = path.stat()
    os.utime(path, ns=(stat.st_atime_ns, stat.st_mtime_ns + ns))


def test_the_manifest_records_layout_size_frames_and_digest(scenes: Path, tmp_path: Path):
    path = tmp_path / "scans.json"
    write_manifest(path, build_manifest(scenes, folders(scenes)))
    value = json.loads(path.read_text())
    assert value["version"] == 2 and value["scenes_root"] == str(scenes)
    export, sens = value["scenes"]["scene0001_00"], value["scenes"]["scene0002_00"]
    assert (export["layout"], export["frames"]) == ("export", 4)
    assert (sens["layout"], sens["frames"]) == ("sens", 5)
    sens_file = scenes / "scene0002_00" / "scene0002_00.sens"
    assert sens["bytes"] == sens_file.stat().st_size
    assert set(export) == set(sens) == {"layout", "bytes", "frames", "digest"}  # no stats
    stats = json.loads((tmp_path / ".scans.json.stat").read_text())["stats"]
    stat = sens_file.stat()
    assert stats["scene0002_00"] == ["sens", stat.st_size, stat.st_mtime_ns, stat.st_ino]
    manifest = read_manifest(path)
    assert manifest.scene_ids == ["scene0001_00", "scene0002_00"]
    assert manifest.entry("scene0002_00").digest == sens["digest"]
    assert manifest.open("scene0002_00", min_frames=5).layout == "sens"
    assert manifest.open("scene0001_00").layout == "export"


def test_an_unchanged_entry_is_reused_and_a_changed_one_is_not(scenes: Path):
    sens_dir, export_dir = scenes / "scene0002_00", scenes / "scene0001_00"
    first = build_manifest(scenes, folders(scenes))
    known = (first.stats["scene0002_00"], first.entries["scene0002_00"])
    # the same size and mtime: reused without reading (even a same-size edit is not seen)
    sens_file = sens_dir / "scene0002_00.sens"
    stat = sens_file.stat()
    raw = bytearray(sens_file.read_bytes())
    raw[320] ^= 0x01  # a pose byte of frame 0
    sens_file.write_bytes(bytes(raw))
    os.utime(sens_file, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert index_scan(sens_dir, known)[1] is known[1]
    assert index_scan(sens_dir)[1].digest != known[1].digest
    # another file put in its place with the same size and mtime: indexed again
    replacement = sens_dir / "new.sens"
    replacement.write_bytes(sens_file.read_bytes())
    os.utime(replacement, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    replacement.replace(sens_file)
    assert index_scan(sens_dir, known)[1] is not known[1]
    # a touched file is read again but, its content unchanged, keeps its digest
    bump(sens_file)
    again = build_manifest(scenes, folders(scenes), first)
    assert again.entries["scene0001_00"] is first.entries["scene0001_00"]
    assert again.stats["scene0002_00"] != first.stats["scene0002_00"]
    bump(export_dir / "pose" / "2.txt")
    assert index_scan(export_dir)[1] == first.entries["scene0001_00"]
    # a changed byte of an export's image changes its digest
    jpeg = export_dir / "color" / "1.jpg"
    data = bytearray(jpeg.read_bytes())
    data[-10] ^= 0xFF
    jpeg.write_bytes(bytes(data))
    assert index_scan(export_dir)[1].digest != first.entries["scene0001_00"].digest


def test_a_copy_of_the_scans_gives_the_same_manifest_bytes(scenes: Path, tmp_path: Path):
    """New mtimes and inodes (a copy, a fresh clone's demo) change no byte of the manifest:
    what DVC tracks is content."""
    import shutil

    a, b = tmp_path / "a" / "scans.json", tmp_path / "b" / "scans.json"
    write_manifest(a, build_manifest("scenes", folders(scenes)))
    copy = tmp_path / "copy"
    shutil.copytree(scenes, copy)  # new inodes and mtimes
    for path in copy.rglob("*"):
        bump(path, 7 * 10**9)
    write_manifest(b, build_manifest("scenes", folders(copy)))
    assert a.read_bytes() == b.read_bytes()
    assert stats_path(a).read_bytes() != stats_path(b).read_bytes()


def test_open_refuses_a_scan_changed_after_indexing(scenes: Path, tmp_path: Path):
    path = tmp_path / "scans.json"
    write_manifest(path, build_manifest(scenes, folders(scenes)))
    manifest = read_manifest(path)
    sens_file = scenes / "scene0002_00" / "scene0002_00.sens"
    bump(sens_file)
    with pytest.raises(InputError) as caught:
        manifest.open("scene0002_00")
    assert str(caught.value) == (
        f"{sens_file}: changed since index-scans (size/mtime); rerun `dvc repro`"
    )
    (scenes / "scene0001_00" / "color" / "3.jpg").unlink()
    with pytest.raises(InputError, match="scene0001_00: changed since index-scans"):
        manifest.open("scene0001_00")
    with pytest.raises(InputError, match="lists no scan 'scene0003_00'"):
        manifest.open("scene0003_00")


@pytest.mark.parametrize(
    "text, problem",
    [
        ("[]", "not a scan manifest of version 2"),
        ("{", "not JSON"),
        ('{"version": 2, "scenes_root": "x", "scenes": {"a": {"layout": "sens"}}}', "needs"),
    ],
)
def test_a_bad_manifest_is_a_one_line_error(tmp_path: Path, text: str, problem: str):
    path = tmp_path / "scans.json"
    path.write_text(text)
    with pytest.raises(InputError, match=problem):
        read_manifest(path)


def index_args(scenes: Path, out: Path, params: Path) -> list[str]:
    return ["index-scans", "--scenes-root", str(scenes), "--out", str(out), "--params", str(params)]


def test_index_scans_is_byte_identical_on_a_rerun_and_follows_a_change(
    scenes: Path, tmp_path: Path
):
    params = tmp_path / "params.yaml"
    params.write_text("scenes: {}\n")
    out = tmp_path / "data" / "scans.json"
    first = runner.invoke(app, index_args(scenes, out, params))
    assert first.exit_code == 0, first.output
    before, stamp = out.read_bytes(), out.stat().st_mtime_ns
    again = runner.invoke(app, index_args(scenes, out, params))
    assert again.exit_code == 0 and "2 entries unchanged" in again.stderr, again.output
    assert out.read_bytes() == before and out.stat().st_mtime_ns == stamp
    names = sorted(p.name for p in out.parent.iterdir())
    assert names == [".scans.json.stat", "scans.json"]  # no temporaries
    bump(scenes / "scene0002_00" / "scene0002_00.sens")  # touched: read again, same content
    assert runner.invoke(app, index_args(scenes, out, params)).exit_code == 0
    assert out.read_bytes() == before
    sens = scenes / "scene0002_00" / "scene0002_00.sens"
    raw = bytearray(sens.read_bytes())
    raw[320] ^= 0x01  # a pose byte of frame 0
    sens.write_bytes(bytes(raw))
    assert runner.invoke(app, index_args(scenes, out, params)).exit_code == 0
    old, new = json.loads(before)["scenes"], json.loads(out.read_text())["scenes"]
    assert new["scene0001_00"] == old["scene0001_00"]
    assert new["scene0002_00"]["digest"] != old["scene0002_00"]["digest"]


def test_index_scans_names_a_bad_scan(scenes: Path, tmp_path: Path):
    params = tmp_path / "params.yaml"
    params.write_text("scenes: {}\n")
    sens_file = scenes / "scene0002_00" / "scene0002_00.sens"
    sens_file.write_bytes(sens_file.read_bytes()[:-200])
    line = error_line(index_args(scenes, tmp_path / "scans.json", params), only_line=True)
    assert line.startswith(f"{sens_file}: ") and "truncated" in line
    assert not (tmp_path / "scans.json").exists()
