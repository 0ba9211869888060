"""Finding the per-scene inputs of a stage: `<folder>/<scene><suffix>`, one per scene."""

from __future__ import annotations

from pathlib import Path

from pipeline.core.errors import InputError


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
        path = folder / f"{only_scene}{suffix}"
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
