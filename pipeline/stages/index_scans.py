"""The `index-scans` stage: the scan manifest (`artifacts.scan_manifest`) of the scenes that
params `scenes` selects, each a `.sens` file or an export, identified from its headers.

A rerun reads the manifest it wrote before, with its stats sidecar, and keeps every entry
whose scan has the same size, mtime and inode, so it stats the scans and reads only the
changed ones; when no content changed the manifest is left as it is, byte for byte.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.artifacts.scan_manifest import (
    MANIFEST,
    ScanManifest,
    build_manifest,
    read_manifest,
    write_manifest,
)
from pipeline.artifacts.user_data import SceneSelection, selected_scenes
from pipeline.core.errors import InputError
from pipeline.core.params import check
from pipeline.core.progress import StageTimer, console, track


def previous_manifest(path: Path) -> ScanManifest | None:
    """The manifest already at `path` to reuse entries from; None when there is none or it
    is not one this version reads (it is then rebuilt whole)."""
    if not MANIFEST.recognises(path):
        return None
    try:
        return read_manifest(path)
    except InputError:
        return None


def selected_folders(
    selection: SceneSelection, scenes_root: Path, splits_root: Path | None
) -> list[Path]:
    """The scene folders `selection` picks, the listed ones absent counted in one line."""
    check(selection, "scenes params")
    folders, absent = selected_scenes(selection, scenes_root, splits_root)
    if absent:
        shown = ", ".join(absent[:5]) + (" ..." if len(absent) > 5 else "")
        console.print(
            f"index-scans: skipped {len(absent)} listed scene(s) not in {scenes_root} "
            f"(scenes.missing: skip): {shown}",
            highlight=False,
        )
    return list(folders.values())


def run(
    selection: SceneSelection, scenes_root: Path, out: Path, splits_root: Path | None = None
) -> ScanManifest:
    """Write the manifest of the selected scans of `scenes_root` to `out`."""
    timer = StageTimer("index-scans", "scenes")
    folders = selected_folders(selection, scenes_root, splits_root)
    previous = previous_manifest(out)
    manifest = build_manifest(scenes_root, track(folders, "indexing scans"), previous)
    write_manifest(out, manifest)
    old = previous.entries if previous is not None else {}
    reused = sum(old.get(s) is e for s, e in manifest.entries.items())
    frames = sum(e.frames for e in manifest.entries.values())
    timer.summary(len(folders), f"{frames} frames, {reused} entries unchanged")
    return manifest
