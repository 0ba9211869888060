"""The scan manifest `data/scans.json` that `index-scans` writes: which scans a run reads,
and a content identity of each, so that later stages neither walk nor hash them again.

    {"version": 2, "scenes_root": "<as given>",
     "scenes": {"<scene>": {"layout": "sens" | "export", "bytes": ..., "frames": ...,
                            "digest": "<sha256>"}}}

`bytes` is the `.sens` file's size, or the total size of the export's files (`color/ depth/
pose/ intrinsic/`). The `digest` is of content only, so the manifest is the same bytes on
any machine that holds the same scans (a copy, a fresh clone's demo): for a `.sens`, its size
and every header byte (the file header and every frame's pose, timestamps and byte counts,
read by seeking, about 4 us a frame); for an export, every file's relative name, size and
SHA-256. A `.sens` frame's image bytes rewritten in place to the same length are therefore
not seen (ScanNet's downloads are never edited in place); any re-encoding changes a byte
count.

Stats are not content: each scan's (layout, bytes, mtime, inode) at indexing time go to a
sidecar beside the manifest, `.scans.json.stat`, which no stage depends on. A rerun reuses
the entry of every scan whose stats are unchanged (reindexing all of ScanNet takes seconds),
and `ScanManifest.open` refuses a scan whose size or mtime moved since it was indexed.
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
from pipeline.core.ownership import OutputKind, json_with

MANIFEST_VERSION = 2
STATS_VERSION = 1
LAYOUTS = ("sens", "export")
EXPORT_FOLDERS = ("color", "depth", "pose", "intrinsic")
TEXT_FOLDERS = ("pose", "intrinsic")  # their contents enter an export's digest
MANIFEST = json_with("a scan manifest", "version", "scenes_root", "scenes")
STATS = json_with("a scan stat record", "version", "scenes_root", "stats")
Stat = tuple[str, int, int, int]  # (layout, bytes, mtime_ns, inode) of a scan


@dataclasses.dataclass(frozen=True)
class ScanEntry:
    """One scan of the manifest: content only."""

    layout: str  # "sens" or "export"
    bytes: int
    frames: int  # every frame of the scan, usable or not
    digest: str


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


def scan_stat(folder: Path) -> Stat:
    """(layout, bytes, mtime_ns, inode) of the scan in scene folder `folder`, from stats (an
    export's newest mtime of its files and folders: adding or removing a file moves it)."""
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
    """(frames, digest part) of an export: every file's relative name, size and SHA-256."""
    digest = hashlib.sha256()
    frames = 0
    for name, stat in _export_files(folder):
        sub, _, stem = name.partition("/")
        if not stem:
            continue  # a folder
        with (folder / name).open("rb") as stream:
            content = hashlib.file_digest(stream, "sha256").hexdigest()
        digest.update(f"{name}\0{stat.st_size}\0{content}\0".encode())
        frames += sub == "color" and stem.lower().endswith(".jpg") and stem[:-4].isdigit()
    return frames, digest.hexdigest()


def index_scan(
    folder: Path, previous: tuple[Stat, ScanEntry] | None = None
) -> tuple[Stat, ScanEntry]:
    """(stats, manifest entry) of the scan in `folder`: `previous`'s entry itself when its
    stats are what the folder has now, else read from the headers (an export's files)."""
    stat = scan_stat(folder)
    if previous is not None and previous[0] == stat:
        return stat, previous[1]
    layout, size = stat[:2]
    if layout == "sens":
        index = index_sens(sens_file(folder))
        frames, part = index.n_frames, index.headers_sha256
    else:
        frames, part = _export_digest(folder)
    return stat, ScanEntry(layout, size, frames, fingerprint(MANIFEST_VERSION, layout, size, part))


@dataclasses.dataclass(frozen=True)
class ScanManifest:
    """The scans a run reads: `scenes_root`, an entry per scene id, and the stats each scan
    had when it was indexed (from the sidecar; empty when it is missing)."""

    scenes_root: str
    entries: dict[str, ScanEntry]
    stats: dict[str, Stat] = dataclasses.field(default_factory=dict)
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
        and mtime are still those it was indexed with (not its inode: a copy is the same)."""
        entry = self.entry(scene_id)
        folder = self.folder(scene_id)
        scan = sens_file(folder) if entry.layout == "sens" else folder
        indexed = self.stats.get(scene_id)
        if indexed is None:
            where = stats_path(self.source) if self.source else scan
            raise InputError(where, f"no stats of scan {scene_id!r} (rerun index-scans)")
        if scan_stat(folder)[:3] != tuple(indexed[:3]):
            raise InputError(scan, "changed since index-scans (size/mtime); rerun `dvc repro`")
        return open_scene(folder, min_frames)

    def to_json(self) -> str:
        """The manifest file's text: content only, sorted keys, so that equal scans give
        equal bytes on any machine."""
        scenes = {s: dataclasses.asdict(self.entries[s]) for s in self.scene_ids}
        value = {"version": MANIFEST_VERSION, "scenes_root": self.scenes_root, "scenes": scenes}
        return json.dumps(value, indent=1, sort_keys=True) + "\n"

    def stats_json(self) -> str:
        """The sidecar's text: each scan's stats when it was indexed."""
        stats = {s: list(self.stats[s]) for s in sorted(self.stats)}
        value = {"version": STATS_VERSION, "scenes_root": self.scenes_root, "stats": stats}
        return json.dumps(value, indent=1, sort_keys=True) + "\n"


def stats_path(manifest: Path) -> Path:
    """The stats sidecar of a manifest: `.scans.json.stat` beside `scans.json`."""
    return manifest.with_name(f".{manifest.name}.stat")


def build_manifest(
    scenes_root: Path | str, folders: Iterable[Path], previous: ScanManifest | None = None
) -> ScanManifest:
    """The manifest of the scans in `folders` (scene folders of `scenes_root`), reusing
    the entries of `previous` (a manifest of the same `scenes_root`) whose stats hold."""
    same_root = previous is not None and previous.scenes_root == str(scenes_root)
    old_entries = previous.entries if previous is not None and same_root else {}
    old_stats = previous.stats if previous is not None and same_root else {}
    entries, stats = {}, {}
    for folder in folders:
        scene = folder.name
        known = None
        if scene in old_entries and scene in old_stats:
            known = (old_stats[scene], old_entries[scene])
        stats[scene], entries[scene] = index_scan(folder, known)
    return ScanManifest(str(scenes_root), entries, stats)


def _write_if_changed(path: Path, text: str, kind: OutputKind) -> None:
    """Write `text` to `path` atomically, unless it already holds exactly that."""
    if path.is_file() and kind.recognises(path) and path.read_text() == text:
        return
    with atomic_path(path, kind) as tmp:
        tmp.write_text(text)


def write_manifest(path: Path | str, manifest: ScanManifest) -> None:
    """Write the manifest and its stats sidecar, each atomically; an unchanged one is left
    untouched, mtime and all (DVC then sees nothing to rerun)."""
    path = Path(path)
    _write_if_changed(stats_path(path), manifest.stats_json(), STATS)
    _write_if_changed(path, manifest.to_json(), MANIFEST)


def _entry(path: Path, scene_id: str, value: object) -> ScanEntry:
    fields = {f.name: f.type for f in dataclasses.fields(ScanEntry)}
    if not isinstance(value, dict) or set(value) != set(fields):
        raise InputError(path, f"scene {scene_id!r}: an entry needs exactly {sorted(fields)}")
    ints = ("bytes", "frames")
    if (value["layout"] not in LAYOUTS or not isinstance(value["digest"], str)
            or not all(type(value[k]) is int and value[k] >= 0 for k in ints)):  # fmt: skip
        raise InputError(path, f"scene {scene_id!r}: malformed entry {value}")
    return ScanEntry(**value)


def _stats(path: Path, scenes_root: str) -> dict[str, Stat]:
    """The stats sidecar of the manifest at `path`, or {} when it is missing, unreadable or
    of another root (index-scans then reads every scan again)."""
    sidecar = stats_path(path)
    try:
        value = json.loads(sidecar.read_bytes())
    except (OSError, ValueError, RecursionError):
        return {}
    if not isinstance(value, dict) or value.get("version") != STATS_VERSION:
        return {}
    stats = value.get("stats")
    if value.get("scenes_root") != scenes_root or not isinstance(stats, dict):
        return {}
    return {
        scene: tuple(stat)  # type: ignore[misc]
        for scene, stat in stats.items()
        if isinstance(stat, list) and len(stat) == 4 and stat[0] in LAYOUTS
        and all(type(v) is int for v in stat[1:])
    }  # fmt: skip


def read_manifest(path: Path | str) -> ScanManifest:
    """Read and check the manifest `index-scans` wrote at `path`, with its stats sidecar."""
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
    return ScanManifest(root, entries, _stats(path, root), path)
