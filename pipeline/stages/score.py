"""`splattalk score`: one predictions file against a benchmark's annotations (outside the DAG).

The `evaluate` stage scores every answered dataset the same way (`pipeline.metrics.score`);
this command scores one file, for instance another model's published predictions.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.core.params import check
from pipeline.core.progress import StageTimer
from pipeline.metrics.score import (
    SCORES_FILE,
    ScoreParams,
    lazy_judge,
    score,
    summary,
    write_metrics,
)


def run(
    params: ScoreParams,
    dataset: str,
    predictions: Path,
    annotations: Path,
    out: Path,
    skip_bad_lines: bool = False,
    device: str = "auto",
) -> dict[str, Any]:
    """Score, write `out` (JSON) atomically and print the summary line; returns the metrics."""
    check(params, "score params")
    SCORES_FILE.check(Path(out))  # before scoring: a path that is not ours fails at once
    timer = StageTimer("score", "questions")
    judge = lazy_judge(params, device) if dataset == "msqa" else None
    metrics = score(
        dataset,
        predictions,
        annotations,
        params.protocol,
        prediction_field=params.prediction_field,
        skip_bad_lines=skip_bad_lines,
        judge=judge,
        judge_name=params.judge,
    )
    write_metrics(metrics, out)
    timer.summary(metrics["n"], extra=summary(metrics))
    return metrics
