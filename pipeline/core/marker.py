"""The marker a disabled stage writes as its whole output: `<out>/disabled.json`.

DVC has no conditional stages, so a stage that a profile turns off (`finetune` without LoRA,
`synth` in a real profile) stays in the DAG and writes only this file.
"""

from __future__ import annotations

from pathlib import Path

from pipeline.core.atomic import atomic_path
from pipeline.core.ownership import DISABLED, OutputKind, either

MARKER = "disabled.json"


def write_disabled(out: Path, enabled: OutputKind) -> Path:
    """Replace `out` by a folder holding only `disabled.json` (`{"enabled": false}`); what is
    at `out` must be this marker or the stage's `enabled` output kind."""
    with atomic_path(out, either(enabled, DISABLED)) as tmp:
        tmp.mkdir()
        (tmp / MARKER).write_text('{"enabled": false}\n')
    return Path(out) / MARKER
