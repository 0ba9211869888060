"""ScanNet's split files (`scannetv2_<split>.txt`): which scenes a split lists."""

from __future__ import annotations

from pathlib import Path

from pipeline.core.errors import InputError
from pipeline.core.text import read_text


def read_split(path: Path) -> list[str]:
    """Scene ids from a ScanNet split file: one per line; blank lines and `#` comments skipped."""
    if not path.is_file():
        raise InputError(path, "split file not found")
    lines = (line.split("#", 1)[0].strip() for line in read_text(path).splitlines())
    scenes = [line for line in lines if line]
    if not scenes:
        raise InputError(path, "split file lists no scenes")
    return scenes
