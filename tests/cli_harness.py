"""What the fault tests share: a tree's bytes, and a command that must fail in one line."""

from __future__ import annotations

import hashlib
from pathlib import Path

from typer.testing import CliRunner

from pipeline.cli import app

runner = CliRunner()


def digest(root: Path) -> dict[str, str]:
    """Every file under `root` (hidden ones too) by relative path -> SHA-256."""
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def error_line(args: list[str], only_line: bool = False) -> str:
    """Run a command that must fail on bad input: exit 2, no traceback, and its last stderr
    line the one-line error (with `only_line`, its only one); returns that line without the
    `splattalk <cmd>: error: ` part."""
    result = runner.invoke(app, args)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = result.stderr.strip().splitlines()
    assert not only_line or len(lines) == 1, result.stderr
    prefix = f"splattalk {args[0]}: error: "
    assert lines[-1].startswith(prefix), result.stderr
    return lines[-1].removeprefix(prefix)
