"""Long loops report progress in logs that are not a terminal (CI, `dvc repro | tee`)."""

from __future__ import annotations

import io

from rich.console import Console

from pipeline.core import progress


def test_track_without_a_terminal_prints_plain_progress_lines(monkeypatch):
    stream = io.StringIO()
    monkeypatch.setattr(progress, "console", Console(file=stream, force_terminal=False))
    monkeypatch.setattr(progress, "LOG_EVERY_S", 0.0)
    assert list(progress.track(["a", "b", "c"], "sampling frames")) == ["a", "b", "c"]
    lines = stream.getvalue().splitlines()
    assert [line.split(" (")[0] for line in lines] == [
        "sampling frames: 1/3",
        "sampling frames: 2/3",
        "sampling frames: 3/3",
    ]


def test_track_is_quiet_between_log_intervals(monkeypatch):
    stream = io.StringIO()
    monkeypatch.setattr(progress, "console", Console(file=stream, force_terminal=False))
    assert list(progress.track(range(100), "encoding")) == list(range(100))
    assert stream.getvalue() == ""  # 100 quick items: under LOG_EVERY_S, no line
