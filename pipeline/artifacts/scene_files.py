"""Finding the per-scene inputs of a stage: `<folder>/<scene><suffix>`, one per scene."""

from __future__ import annotations

from pathlib import Path

from pipeline.core.errors import InputError


def scene_path(folder: Path | str, scene: str, suffix: str) -> Path:
    """`<folder>/<scene><suffix>` for a scene id given by the user (`--scene`, a QA file); an
    id that is a path (`../x`, `/abs`, `a/b`) would reach outside `folder` and is an error."""
    if Path(scene).name != scene or scene in ("", ".", ".."):
        raise InputError(f"scene {scene!r}", f"not a scene of {folder} (a name, not a path)")
    return Path(folder) / f"{scene}{suffix}"


def scene_paths(
    folder: Path | str, suffix: str, what: str, only_scene: str | None = None
) -> dict[str, Path]:
    """scene id -> `<folder>/<scene><suffix>`, sorted, hidden temporaries left out; or just
    `only_scene`. `what` names the artifact in errors ("views store", "scene folder");
    `suffix` "" takes every sub-folder (the scenes of a ScanNet export)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, f"folder of {what}s not found")
    if only_scene is not None:
        path = scene_path(folder, only_scene, suffix)
        if not path.exists():
            raise InputError(path, f"{what} not found")
        return {only_scene: path}
    paths = sorted(
        p
        for p in folder.iterdir()
        if p.name.endswith(suffix) and not p.name.startswith(".") and (suffix or p.is_dir())
    )
    if not paths:
        raise InputError(folder, f"no {what}s" + (f" (<scene>{suffix})" if suffix else ""))
    return {p.name.removesuffix(suffix): p for p in paths}
