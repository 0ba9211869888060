"""The paper's results tables in Markdown: our run's rows, then the paper's published rows.

Table 1 is ScanQA (val) + SQA3D (test) in the paper's columns (BLEU stays in the metrics
files), Table 2 is MSR3D's LLM-Match by question type. The published rows (every cell of
the paper's Tables 1-4, baselines included) live in `paper_results.yaml` (package data,
with their source); every row the paper printed is labelled "(paper)" and sits in its own
table below this run's, so it is never mistaken for a number of this run. A run on the
demo's synthetic rooms is labelled a smoke test: its numbers say the pipeline works, not how
well it answers, and cannot be compared with the paper's. An LLM-Match mean over no scored
reply prints as "n/a (k of n unscored)", never as a number.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from importlib import resources
from typing import Any

import yaml

from pipeline.metrics import llm_match

Column = tuple[str, str, str]  # (dataset, metric key in reports/metrics, header)
SYNTHETIC_PREFIX = "synth"  # the demo's scene ids (`pipeline.stages.synth.scene_id`)
LLM_MATCH = "LLM-Match."

TABLE1: tuple[Column, ...] = (
    ("scanqa", "CIDEr", "ScanQA CIDEr"),
    ("scanqa", "METEOR", "ScanQA METEOR"),
    ("scanqa", "ROUGE_L", "ScanQA ROUGE"),
    ("scanqa", "EM@1", "ScanQA EM@1"),
    ("scanqa", "EM@1-R", "ScanQA EM@1-R"),
    ("sqa3d", "EM@1", "SQA3D EM@1"),
    ("sqa3d", "EM@1-R", "SQA3D EM@1-R"),
)
TABLE2: tuple[Column, ...] = tuple(
    ("msqa", f"LLM-Match.{c}", c) for c in (*llm_match.COLUMNS, "Overall")
)


@dataclasses.dataclass(frozen=True)
class RunSettings:
    """What produced the answers, printed in the tables' row label."""

    model: str
    sampler: str
    n_blocks: int
    lora: bool


def paper_results() -> dict[str, Any]:
    """The published rows and their source (`paper_results.yaml`)."""
    text = resources.files("pipeline.metrics").joinpath("paper_results.yaml").read_text()
    return yaml.safe_load(text)


def lookup(metrics: dict[str, Any], dotted: str) -> float | None:
    """`metrics["a"]["b"]` for "a.b"; None where a key is missing or the value is not a number."""
    value: Any = metrics
    for key in dotted.split("."):
        if not isinstance(value, dict) or key not in value:
            return None
        value = value[key]
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else None


def is_synthetic(scene_id: str) -> bool:
    """Whether a scene is one of the demo's procedural rooms (not a ScanNet scan)."""
    return scene_id.startswith(SYNTHETIC_PREFIX)


def _cell(value: float | None) -> str:
    return "–" if value is None else f"{value:.1f}"


def unscored_note(metrics: dict[str, Any], key: str) -> str | None:
    """For an LLM-Match cell with unscored replies: "(k of n unscored)" after the value, or
    "n/a (k of n unscored)" when no reply was scored; None for any other cell."""
    failures = metrics.get("parse_failures")
    if not key.startswith(LLM_MATCH) or not failures:
        return None
    column = key.removeprefix(LLM_MATCH)
    counts = metrics.get("counts", {})
    # a metrics file from before `unscored`: known per column only when none was scored
    unscored = metrics.get("unscored") or (counts if failures == metrics["n"] else {})
    if column == "Overall":
        k, n = failures, metrics["n"]
    else:
        k, n = unscored.get(column), counts.get(column)
    # none scored: a number stored anyway is the old files' fill-in (unparsed = mark 1 = 0)
    value = None if failures == metrics["n"] else lookup(metrics, key)
    shown = "n/a" if value is None else f"{value:.1f}"
    if k is None or n is None:
        return None if value is not None else "n/a (unscored)"
    return f"{shown} ({k} of {n} unscored)" if k else None


def published_cell(value: float | None) -> str:
    """A published number as printed: one decimal, two where the paper gives two (26.73)."""
    if value is None:
        return "–"
    return f"{value:.1f}" if round(value, 1) == value else f"{value:.2f}"


def markdown_table(
    columns: Sequence[Column],
    rows: list[tuple[str, dict[str, Any]]],
    cell: Callable[[float | None], str] = _cell,
) -> str:
    """Rows of (label, {dataset: metrics}) under `columns`, each number printed by `cell`
    (one decimal); a missing number prints as '–', an LLM-Match cell with unscored replies
    says how many (`unscored_note`)."""
    lines = [
        "| Method | " + " | ".join(header for _, _, header in columns) + " |",
        "|---|" + "---:|" * len(columns),
    ]
    for label, by_dataset in rows:
        found = [(by_dataset.get(d, {}), key) for d, key, _ in columns]
        cells = [unscored_note(m, key) or cell(lookup(m, key)) for m, key in found]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def blocks_used_note(requested: int, results: dict[str, dict[str, Any]]) -> str:
    """The row label's ' (used 20)' when the mean `visual_blocks` differ from `requested`."""
    used = sorted({round(m.get("visual_blocks", 0), 1) for m in results.values()})
    return "" if used == [requested] else f" (used {', '.join(f'{u:g}' for u in used)})"


def run_label(settings: RunSettings, results: dict[str, dict[str, Any]]) -> str:
    """This run's row label: the sampler, blocks asked for and used, LoRA, the model, and
    "(smoke test, synthetic rooms)" where it answered the demo's rooms."""
    blocks = f"{settings.n_blocks} blocks{blocks_used_note(settings.n_blocks, results)}"
    tuned = "LoRA" if settings.lora else "zero-shot"
    smoke = " (smoke test, synthetic rooms)" if synthetic(results) else ""
    return f"**this run**: {settings.sampler}, {blocks}, {tuned}, `{settings.model}`{smoke}"


def paper_label(row: dict[str, Any]) -> str:
    """A published row's label: its name, its group where the paper gives one, "(paper)"."""
    group = f" [{row['group']}]" if row.get("group") else ""
    return f"{row['label']}{group} (paper)"


def _paper_rows(table: dict[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    return [(paper_label(row), row) for row in table["rows"]]


def synthetic(results: dict[str, dict[str, Any]]) -> bool:
    """Whether this run answered any synthetic room (`synthetic_scenes` of evaluate)."""
    return any(m.get("synthetic_scenes") for m in results.values())


def _table(title: str, columns: Sequence[Column], ours: list[tuple[str, dict[str, Any]]],
           published: dict[str, Any], caveat: str) -> list[str]:
    """One of the paper's tables: this run's rows, then the published rows in their own
    table under `caveat`."""
    return [
        f"## {title}",
        "",
        markdown_table(columns, ours),
        "",
        f"### {title}, the paper's rows",
        "",
        caveat,
        "",
        markdown_table(columns, _paper_rows(published)),
        "",
        published["note"].strip(),
        "",
    ]


def render(results: dict[str, dict[str, Any]], settings: RunSettings, split: str,
           blind: dict[str, dict[str, Any]] | None = None) -> str:
    """reports/tables.md: Table 1 and Table 2, each as our rows (then, when given, the same
    model's blind row: no visual tokens) and, below, the paper's rows in a table of their own."""
    paper = paper_results()
    ours = [(run_label(settings, results), results)]
    if blind:
        ours.append((f"**this run, blind**: no visual tokens, `{settings.model}`", blind))
    protocols = ", ".join(f"{d} {m['protocol']}" for d, m in results.items())
    counts = ", ".join(f"{d} n = {m['n']}" for d, m in results.items())
    smoke = synthetic(results)
    caveat = (
        f"The published numbers of {paper['source']}, copied for reference; they were not "
        "produced by this run"
        + (", and this run's synthetic rooms cannot be compared with them."
           if smoke else ".")
    )
    parts = [
        "# Results",
        "",
        f"This run answered the `{split}` split ({counts})"
        + (": a smoke test on the demo's synthetic rooms" if smoke else "")
        + f"; scoring protocols: {protocols} (docs/scoring.md)."
        + (" Its numbers check that the pipeline runs end to end; they are not a result of "
           "SplatTalk and cannot be compared with the paper's." if smoke else ""),
        "",
        *_table("Table 1: ScanQA and SQA3D", TABLE1, ours, paper["table1"], caveat),
        *_table("Table 2: MSR3D (LLM-Match)", TABLE2, ours, paper["table2"], caveat),
        *_judge_note(results.get("msqa")),
    ]
    return "\n".join(parts)


def _judge_note(msqa: dict[str, Any] | None) -> list[str]:
    """Who graded this run's Table 2, beside who graded the paper's: not the same judge."""
    if not msqa:
        return []
    failures = msqa.get("parse_failures", 0)
    return [
        f"This run's LLM-Match was graded by `{msqa.get('judge')}` with this project's judge "
        f"prompt ({failures} of {msqa['n']} replies held no score and are left out of the "
        "means). The published MSR3D rows "
        "were graded by GPT-4o with MSR3D's own prompt, which is not public: the two columns "
        "are not comparable.",
        "",
    ]
