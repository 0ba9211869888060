"""The `evaluate` stage: score every answered dataset, then lay the numbers out as the paper.

For each dataset of the answer stage (the `answer` section's benchmarks),
`data/answers/<dataset>.jsonl` is scored against the dataset's own annotation file in
`data/qa` (ScanQA's file, SQA3D's annotation file, MSQA's file) with the `score` params, into
`reports/metrics/<dataset>.json` (DVC metrics). `reports/tables.md` then shows them in the
layout of the paper's Table 1 (ScanQA + SQA3D) and Table 2 (MSR3D), above the paper's
published rows in tables of their own (`pipeline.metrics.tables`).

Each metrics file also records `visual_blocks`: the mean number of 729-token blocks the LLM
saw per scene (from `data/selected`), which can be fewer than `n_blocks` asks for on small
scenes; the ablation tables read it. `synthetic_scenes` counts the demo's procedural rooms
among the answered scenes: the tables label such a run a smoke test.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline.artifacts.gaussians import read_metadata
from pipeline.artifacts.qa import Benchmarks, answers_name
from pipeline.artifacts.selected import n_blocks_of
from pipeline.artifacts.trained_scenes import trained_evaluated
from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.ownership import OutputKind, distinct_outputs, text_starting
from pipeline.core.params import check
from pipeline.core.progress import StageTimer, console
from pipeline.core.text import parse_json, read_text
from pipeline.metrics import score, tables

RESULTS_TABLES = text_starting("a results table", b"# Results\n")


def _scores_folder(path: Path) -> bool:
    """A folder of nothing but scores files (`<answers>.json`)."""
    return path.is_dir() and all(
        p.suffix == ".json" and score.SCORES_FILE.recognises(p)
        for p in path.iterdir()
        if not p.name.startswith(".")
    )


METRICS_FOLDER = OutputKind("a folder of scores files", _scores_folder)


def visual_blocks(selected_dir: Path, scenes: set[str]) -> float:
    """Mean `n_blocks` actually selected over `scenes` (the selection files' metadata)."""
    counts = []
    for scene in sorted(scenes):
        path = Path(selected_dir) / f"{scene}.parquet"
        if not path.is_file():
            raise InputError(path, f"scene {scene} was answered but has no selected tokens")
        counts.append(n_blocks_of(read_metadata(path), path))
    return sum(counts) / len(counts)


def answered_scenes(predictions: Path) -> set[str]:
    """The scene ids of an answers JSONL (our own format: `scene_id` on every line)."""
    if not predictions.is_file():
        raise InputError(predictions, "answers file not found (run the answer stage)")
    scenes = set()
    lines = read_text(predictions).split("\n")  # not splitlines: U+2028 may be in an answer
    for number, line in enumerate(lines, start=1):
        if line.strip():
            where = f"{predictions}:{number}"
            try:
                scenes.add(parse_json(line, where)["scene_id"])
            except (KeyError, TypeError) as err:
                raise InputError(where, f"not an answers line ({err})") from err
    return scenes


def run(
    params: score.ScoreParams,
    benchmarks: Benchmarks,
    settings: tables.RunSettings,
    qa_dir: Path,
    answers_dir: Path,
    selected_dir: Path,
    metrics_out: Path,
    tables_out: Path,
    device: str = "auto",
    blind: bool = False,
    models: dict[str, Path] | None = None,
) -> dict[str, dict[str, Any]]:
    """Score each of `benchmarks.datasets` (and, with `blind`, its `<dataset>.blind.jsonl`
    answers); write `metrics_out/<name>.json` and `tables_out`. A scene that a model of
    `models` (name -> folder: the 3D model, the LoRA) was trained on is not scored unless
    `params.allow_trained_scenes`; each metrics file records how many there were."""
    distinct_outputs(metrics_out, tables_out)
    METRICS_FOLDER.check(Path(metrics_out))  # before scoring: a path not ours fails at once
    RESULTS_TABLES.check(Path(tables_out))
    check(params, "score params")
    timer = StageTimer("evaluate", "questions")
    judge = score.lazy_judge(params, device)
    results: dict[str, dict[str, Any]] = {}
    for dataset, no_tokens in [(d, b) for d in benchmarks.datasets for b in (False, True)[
            : 1 + blind]]:
        name = answers_name(dataset, no_tokens)
        predictions = Path(answers_dir) / f"{name}.jsonl"
        annotations = benchmarks.annotations(dataset, qa_dir)
        scenes = answered_scenes(predictions)
        trained = trained_evaluated(scenes, models or {}, params.allow_trained_scenes)
        blocks = 0.0 if no_tokens else visual_blocks(selected_dir, scenes)
        metrics = score.score(
            dataset,
            predictions,
            annotations,
            params.protocol,
            prediction_field=params.prediction_field,
            judge=judge if dataset == "msqa" else None,
            judge_name=params.judge,
        )
        results[name] = metrics | {
            "visual_blocks": blocks,
            "trained_on_evaluated_scenes": trained,
            "synthetic_scenes": sum(map(tables.is_synthetic, scenes)),
        }
        console.print(f"evaluate: {name}: {score.summary(metrics)}", highlight=False)
    with atomic_path(metrics_out, METRICS_FOLDER) as tmp:
        tmp.mkdir()
        for name, metrics in results.items():
            score.write_metrics(metrics, tmp / f"{name}.json")
    ours = {d: results[d] for d in benchmarks.datasets}
    no_tokens = {d: results[answers_name(d, True)] for d in benchmarks.datasets} if blind else {}
    with atomic_path(tables_out, RESULTS_TABLES) as tmp:
        tmp.write_text(tables.render(ours, settings, benchmarks.split, blind=no_tokens))
    timer.summary(sum(m["n"] for m in results.values()), extra=f"-> {metrics_out}, {tables_out}")
    return results
