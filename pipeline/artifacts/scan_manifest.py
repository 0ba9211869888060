"""The scan manifest `data/scans.json` that `index-scans` writes: which scans a run reads,
and a cheap content identity of each, so that later stages neither walk nor hash them again.

    {"version": 1, "scenes_root": "<as given>",
     "scenes": {"<scene>": {"layout": "sens" | "export", "bytes": ..., "mtime_ns": ...,
                            "inode": ..., "frames": ..., "digest": "<sha256>"}}}

`bytes`, `mtime_ns` and `inode` are the `.sens` file's size, mtime and inode, or the total
size and the newest mtime of the export's files and folders (`color/ depth/ pose/
intrinsic/`; a file added, removed or renamed moves its folder's mtime) and the scene
folder's inode. The `digest` is of the size and mtime with, for a `.sens`, every header byte
(the file header and every frame's pose, timestamps and byte counts, read by seeking); for
an export, every file's relative name, size and mtime and the pose and intrinsic texts. The
inode is left out of it, so a copy that keeps mtimes keeps the digest. An entry whose
bytes, mtime and inode are unchanged is reused as it is, so reindexing all of ScanNet takes
seconds.
Consumers read it with `read_manifest` and open a scan with `ScanManifest.open`, which
refuses a scan changed since it was indexed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Iterable
from pathlib import Path

from pipeline.artifacts.scannet import SceneIndex, open_scene, sens_file
from pipeline.artifacts.sens import index_sens
from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.fingerprint import fingerprint
from pipeline.core.ownership import json_with

MANIFEST_VERSION = 1
LAYOUTS = ("sens", "export")
EXPORT_FOLDERS = ("color", "depth", "pose", "intrinsic")
TEXT_FOLDERS = ("pose", "intrinsic")  # their contents enter an export's digest
MANIFEST = json_with("a scan manifest", "version", "scenes_root", "scenes")


@dataclasses.dataclass(frozen=True)
class ScanEntry:
    """One scan of the manifest."""

    layout: str  # "sens" or "export"
    bytes: int
    mtime_ns: int
    inode: int
    frames: int  # every frame of the scan, usable or not
    digest: str

    @property
    def stat(self) -> tuple[str, int, int, int]:
        """What `scan_stat` finds while the scan is unchanged."""
        return self.layout, self.bytes, self.mtime_ns, self.inode


def _export_files(folder: Path) -> list[tuple[str, os.stat_result]]:
    """(relative name, stat) of the export's files and folders, sorted by name."""
    found = []
    for sub in EXPORT_FOLDERS:
        path = folder / sub
        if not path.is_dir():
            continue
        found.append((sub, path.stat()))
        with os.scandir(path) as entries:
            found += [(f"{sub}/{e.name}", e.stat()) for e in entries if e.is_file()]
    if not found:
        raise InputError(folder, f"holds neither {folder.name}.sens nor the export's folders "
                                 f"({'/, '.join(EXPORT_FOLDERS)}/)")  # fmt: skip
    return sorted(found, key=lambda item: item[0])


def scan_stat(folder: Path) -> tuple[str, int, int, int]:
    """(layout, bytes, mtime_ns, inode) of the scan in scene folder `folder`, from stats."""
    if not folder.is_dir():
        raise InputError(folder, "scene folder not found")
    sens = sens_file(folder)
    if sens.is_file():
        stat = sens.stat()
        return "sens", stat.st_size, stat.st_mtime_ns, stat.st_ino
    files = _export_files(folder)
    size = sum(stat.st_size for name, stat in files if "/" in name)
    return "export", size, max(stat.st_mtime_ns for _, stat in files), folder.stat().st_ino


def _export_digest(folder: Path) -> tuple[int, str]:
    """(frames, digest part) of an export: its files' names, sizes and mtimes, and texts."""
    digest = hashlib.sha256()
    frames = 0
    for name, stat in _export_files(folder):
        digest.update(f"{name}\0{stat.st_size}\0{stat.st_mtime_ns}\0".encode())
        sub, _, stem = name.partition("/")
        frames += sub == "color" and stem.lower().endswith(".jpg") and stem[:-4].isdigit()
        if sub in TEXT_FOLDERS and stem:
            digest.update((folder / name).read_bytes() + b"\0")
    return frames, digest.hexdigest()


def index_scan(folder: Path, previous: ScanEntry | None = None) -> ScanEntry:
    """The manifest entry of the scan in `folder`: `previous` itself when its layout, bytes,
    mtime and inode are what the folder has now, else read from the headers (and texts)."""
    stat = scan_stat(folder)
    if previous is not None and previous.stat == stat:
        return previous
    layout, size, mtime_ns, inode = stat
    if layout == "sens":
        index = index_sens(sens_file(folder))
        frames, part = index.n_frames, index.headers_sha256
    else:
        frames, part = _export_digest(folder)
    digest = fingerprint(MANIFEST_VERSION, layout, size, mtime_ns, part)
    return ScanEntry(layout, size, mtime_ns, inode, frames, digest)


@dataclasses.dataclass(frozen=True)
class ScanManifest:
    """The scans a run reads: `scenes_root` and an entry per scene id."""

    scenes_root: str
    entries: dict[str, ScanEntry]
    source: Path | None = None  # the file it was read from (for errors); None: in memory

    @property
    def scene_ids(self) -> list[str]:
        return sorted(self.entries)

    def folder(self, scene_id: str) -> Path:
        return Path(self.scenes_root) / scene_id

    def entry(self, scene_id: str) -> ScanEntry:
        """The entry of `scene_id`; a scene the manifest does not list is an error."""
        if scene_id not in self.entries:
            where = self.source or Path(self.scenes_root)
            raise InputError(where, f"lists no scan {scene_id!r} (rerun index-scans)")
        return self.entries[scene_id]

    def open(self, scene_id: str, min_frames: int = 1) -> SceneIndex:
        """Index the scan of `scene_id` (`scannet.open_scene`), after checking that its size
        and mtime are still those of its entry (not its inode: a copy is the same scan)."""
        entry = self.entry(scene_id)
        folder = self.folder(scene_id)
        scan = sens_file(folder) if entry.layout == "sens" else folder
        if scan_stat(folder)[:3] != entry.stat[:3]:
            raise InputError(scan, "changed since index-scans (size/mtime); rerun `dvc repro`")
        return open_scene(folder, min_frames)

    def to_json(self) -> str:
        """The manifest file's text: sorted keys, no timing or host, so equal manifests are
        equal bytes."""
        scenes = {s: dataclasses.asdict(self.entries[s]) for s in self.scene_ids}
        value = {"version": MANIFEST_VERSION, "scenes_root": self.scenes_root, "scenes": scenes}
        return json.dumps(value, indent=1, sort_keys=True) + "\n"


def build_manifest(
    scenes_root: Path | str, folders: Iterable[Path], previous: ScanManifest | None = None
) -> ScanManifest:
    """The manifest of the scans in `folders` (scene folders of `scenes_root`), reusing
    the unchanged entries of `previous` (a manifest of the same `scenes_root`)."""
    same_root = previous is not None and previous.scenes_root == str(scenes_root)
    old = previous.entries if same_root else {}
    entries = {f.name: index_scan(f, old.get(f.name)) for f in folders}
    return ScanManifest(str(scenes_root), entries)


def write_manifest(path: Path | str, manifest: ScanManifest) -> None:
    """Write the manifest atomically (an unchanged one is left untouched, mtime and all)."""
    path = Path(path)
    text = manifest.to_json()
    if path.is_file() and MANIFEST.recognises(path) and path.read_text() == text:
        return
    with atomic_path(path, MANIFEST) as tmp:
        tmp.write_text(text)


def _entry(path: Path, scene_id: str, value: object) -> ScanEntry:
    fields = {f.name: f.type for f in dataclasses.fields(ScanEntry)}
    if not isinstance(value, dict) or set(value) != set(fields):
        raise InputError(path, f"scene {scene_id!r}: an entry needs exactly {sorted(fields)}")
    ints = ("bytes", "mtime_ns", "inode", "frames")
    if (value["layout"] not in LAYOUTS or not isinstance(value["digest"], str)
            or not all(type(value[k]) is int and value[k] >= 0 for k in ints)):  # fmt: skip
        raise InputError(path, f"scene {scene_id!r}: malformed entry {value}")
    return ScanEntry(**value)


def read_manifest(path: Path | str) -> ScanManifest:
    """Read and check the manifest `index-scans` wrote at `path`."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "scan manifest not found (index-scans writes it)")
    try:
        value = json.loads(path.read_bytes())
    except (ValueError, RecursionError) as err:
        raise InputError(path, f"not JSON ({err.__class__.__name__})") from err
    if not isinstance(value, dict) or value.get("version") != MANIFEST_VERSION:
        raise InputError(path, f"not a scan manifest of version {MANIFEST_VERSION}")
    scenes, root = value.get("scenes"), value.get("scenes_root")
    if not isinstance(scenes, dict) or not isinstance(root, str):
        raise InputError(path, "a scan manifest needs 'scenes_root' (text) and 'scenes' (object)")
    entries = {scene: _entry(path, scene, entry) for scene, entry in scenes.items()}
    return ScanManifest(root, entries, path)
