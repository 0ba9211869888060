"""`splattalk ablate`: the paper's two ablations as DVC experiments, then their tables.

Sampler (paper Table 3): `sampler` = entropy, fps, random, density and frames (the 2D
baseline) at the params' `n_blocks`. Token count (paper Table 4): the params' sampler with
`select_tokens.n_blocks` = 1 and 44. Each variant is queued as a named experiment,
`dvc exp run --queue -n ablate-<axis>-<value> -S <key>=<value>`, the queue is run with
`dvc exp run --run-all`, and `dvc exp show --json` is read back into `reports/ablations.md`
and a bar chart, `reports/ablations.png`. Only the stages downstream of the changed param
rerun (select-tokens, finetune, answer, evaluate); the rest comes from DVC's run cache.

An earlier experiment of the same name (an earlier `ablate`) is replaced; other experiments
and the workspace are left alone. `--report-only --experiments NAME ...` tabulates any
experiments instead (yours, from `dvc exp run -n NAME`), in one table by name.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from collections.abc import Collection, Iterator, Sequence
from pathlib import Path
from typing import Any

from pipeline.artifacts.selected import SAMPLERS
from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.ownership import OutputKind, distinct_outputs, text_starting
from pipeline.core.params import check, param
from pipeline.core.progress import StageTimer, console
from pipeline.metrics import tables

CHART_SOFTWARE = "splattalk ablate"  # the chart's PNG text chunk: how a rerun knows it
TABLES = text_starting("an ablations table", b"# Ablations\n")


def _chart(path: Path) -> bool:
    """A PNG image whose `Software` text chunk is ours."""
    from PIL import Image

    try:
        with Image.open(path) as image:
            return getattr(image, "text", {}).get("Software") == CHART_SOFTWARE
    except (OSError, SyntaxError):
        return False


CHART = OutputKind("an ablations chart", _chart)

PREFIX = "ablate-"
METRICS_DIR = "reports/metrics"
# (dataset, metric key, header) of the ablation tables and chart.
COLUMNS: tuple[tables.Column, ...] = (
    *tables.TABLE1,
    ("msqa", "LLM-Match.Overall", "MSR3D LLM-Match"),
    ("msqa", "EM@1", "MSR3D EM@1"),  # paper Table 4 scores MSR3D by EM@1 and EM@1-R
    ("msqa", "EM@1-R", "MSR3D EM@1-R"),
)
CHART_COLUMNS = ("ScanQA EM@1-R", "SQA3D EM@1-R", "MSR3D LLM-Match")


@dataclasses.dataclass
class AblateParams:
    """The `ablate` section of params.yaml: the two grids and the queue's parallelism."""

    samplers: list[str] = param(factory=lambda: list(SAMPLERS), choices=SAMPLERS)
    blocks: list[int] = param(factory=lambda: [1, 44], ge=1)  # paper Table 4
    jobs: int = param(1, ge=1)  # queued experiments run at once (`dvc exp run --jobs`)


@dataclasses.dataclass(frozen=True)
class Variant:
    """One experiment of the grid: its name, its table and the param it sets."""

    axis: str  # "sampler" | "blocks"
    value: str
    key: str  # the params.yaml key `-S` sets

    @property
    def name(self) -> str:
        return f"{PREFIX}{self.axis}-{self.value}"

    @property
    def override(self) -> str:
        return f"{self.key}={self.value}"


def variants(params: AblateParams) -> list[Variant]:
    """The sampler grid, then the token-count grid; unknown samplers or block counts are errors."""
    check(params, "ablate params")
    return [Variant("sampler", s, "sampler") for s in params.samplers] + [
        Variant("blocks", str(int(b)), "select_tokens.n_blocks") for b in params.blocks
    ]


def dvc(args: Sequence[str], repo: Path) -> str:
    """Run `dvc <args>` (this interpreter's DVC) in `repo`; a failure is an InputError."""
    env = os.environ | {"DVC_NO_ANALYTICS": "1"}
    # The queue's workers run `splattalk` stage commands: keep this environment's bin first.
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    done = subprocess.run(
        [sys.executable, "-m", "dvc", *args], cwd=repo, env=env, capture_output=True, text=True
    )
    if done.returncode != 0:
        lines = [x for x in (done.stderr or done.stdout).splitlines() if x.strip()]
        last = lines[-1].strip() if lines else f"exit status {done.returncode}"
        raise InputError(repo, f"`dvc {' '.join(args)}` failed: {last}")
    return done.stdout


def _experiment_nodes(node: Any) -> Iterator[dict[str, Any]]:
    """Every {name, data} record anywhere in `dvc exp show --json`'s tree."""
    if isinstance(node, dict):
        if isinstance(node.get("name"), str) and isinstance(node.get("data"), dict):
            yield node
        for value in node.values():
            yield from _experiment_nodes(value)
    elif isinstance(node, list):
        for value in node:
            yield from _experiment_nodes(value)


def experiment_metrics(
    show: Any, names: Collection[str] = ()
) -> dict[str, dict[str, dict[str, Any]]]:
    """name -> {dataset: metrics} of the experiments `names` (default: the `ablate-` ones) in
    `dvc exp show --json` (the newest record of a name wins)."""
    found: dict[str, tuple[str, dict[str, dict[str, Any]]]] = {}
    for node in _experiment_nodes(show):
        if not (node["name"] in names if names else node["name"].startswith(PREFIX)):
            continue
        data = node["data"]
        stamp = str(data.get("timestamp") or "")
        by_dataset = {
            Path(path).stem: (entry or {}).get("data", {})
            for path, entry in (data.get("metrics") or {}).items()
            if Path(path).parent.as_posix() == METRICS_DIR
        }
        if node["name"] not in found or stamp >= found[node["name"]][0]:
            found[node["name"]] = (stamp, by_dataset)
    return {name: metrics for name, (_, metrics) in found.items()}


def queue_and_run(grid: list[Variant], repo: Path, jobs: int) -> str | None:
    """Replace earlier experiments of the grid's names, queue every variant, run the queue;
    returns why the run failed (the tables are still written for the experiments that ran)."""
    existing = set(dvc(["exp", "list", "--name-only"], repo).split())
    stale = [v.name for v in grid if v.name in existing]
    if stale:
        dvc(["exp", "remove", *stale], repo)
    for variant in grid:
        dvc(["exp", "run", "--queue", "-n", variant.name, "-S", variant.override], repo)
        console.print(f"ablate: queued {variant.name} ({variant.override})", highlight=False)
    console.print(f"ablate: running {len(grid)} experiments, {jobs} at a time", highlight=False)
    try:
        dvc(["exp", "run", "--run-all", "--jobs", str(jobs)], repo)
    except InputError as err:
        return str(err)
    return None


def render(grid: list[Variant], results: dict[str, dict[str, dict[str, Any]]], sampler: str) -> str:
    """reports/ablations.md: one table per axis, our experiments then the paper's rows."""
    paper = tables.paper_results()
    missing = [v.name for v in grid if v.name not in results]
    parts = ["# Ablations", ""]
    parts.append(
        "Each row is a DVC experiment (`dvc exp show` lists them by name); rows marked (paper) "
        f"are the published numbers of {paper['source']}."
    )
    for axis, title, section in (
        ("sampler", "Gaussian sampling (paper Table 3)", "sampler"),
        ("blocks", f"Visual token count, {sampler} sampling (paper Table 4)", "token_count"),
    ):
        ours = [v for v in grid if v.axis == axis and v.name in results]
        if not ours:
            continue
        rows = [(_row_label(v, results[v.name]), results[v.name]) for v in ours]
        published = [
            (tables.paper_label(row) if "label" in row else f"{_blocks_label(row['blocks'])} "
             "(paper)", row)
            for row in paper[section]["rows"]
        ]  # fmt: skip
        own_columns = paper[section].get("columns")  # the paper's printed columns (Table 3)
        if own_columns:
            columns = [tuple(c) for c in own_columns]
            table = tables.markdown_table(COLUMNS, rows) + "\n\nThe paper's table, as printed:\n\n"
            table += tables.markdown_table(columns, published, tables.published_cell)
        else:
            table = tables.markdown_table(COLUMNS, rows + published)
        parts += ["", f"## {title}", "", table, ""]
        parts.append(paper[section]["note"].strip())
    return _with_missing(parts, missing)


def render_named(names: Sequence[str], results: dict[str, dict[str, dict[str, Any]]]) -> str:
    """reports/ablations.md for experiments chosen by name: one table, a row per experiment."""
    rows = [(f"`{name}`", results[name]) for name in names if name in results]
    parts = [
        "# Ablations",
        "",
        "Each row is the DVC experiment of that name (`dvc exp show` lists them), chosen with "
        "`splattalk ablate --report-only --experiments`; the paper's rows are in "
        "reports/tables.md.",
        "",
        "## Experiments",
        "",
        tables.markdown_table(COLUMNS, rows),
    ]
    return _with_missing(parts, [name for name in names if name not in results])


def _with_missing(parts: list[str], missing: list[str]) -> str:
    """The tables' text, closed by the experiments that have no results."""
    if missing:
        parts += ["", f"Failed or missing experiments: {', '.join(missing)}."]
    return "\n".join(parts) + "\n"


def _blocks_label(blocks: int) -> str:
    return f"{blocks} block{'s' if blocks != 1 else ''} ({blocks * 729:,} tokens)"


def _row_label(variant: Variant, metrics: dict[str, dict[str, Any]]) -> str:
    """`ablate-blocks-44`: 44 blocks (used 20); `ablate-sampler-fps`: fps."""
    if variant.axis == "sampler":
        return f"`{variant.name}`: {variant.value}"
    blocks = int(variant.value)
    return f"`{variant.name}`: {_blocks_label(blocks)}{tables.blocks_used_note(blocks, metrics)}"


def bar_chart(
    names: Sequence[str], results: dict[str, dict[str, dict[str, Any]]], out: Path
) -> None:
    """Grouped bars: per experiment (in `names` order), the headline metric of each benchmark,
    values printed (an unscored one as 0)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    done = [name for name in names if name in results]
    columns = [(d, k, h) for d, k, h in COLUMNS if h in CHART_COLUMNS]
    width = 0.8 / len(columns)
    fig, ax = plt.subplots(figsize=(2.0 + 1.1 * len(done), 3.6), dpi=120)
    top = 1.0
    for i, (dataset, key, header) in enumerate(columns):
        values = [tables.lookup(results[name].get(dataset, {}), key) or 0.0 for name in done]
        top = max(top, *values)
        offset = (i - (len(columns) - 1) / 2) * width
        bars = ax.bar([j + offset for j in range(len(done))], values, width, label=header)
        ax.bar_label(bars, fmt="%.1f", fontsize=6)
    ax.set_xticks(range(len(done)), [name.removeprefix(PREFIX) for name in done], rotation=30)
    ax.set_ylim(0, top * 1.15)
    ax.set_ylabel("score (x100)")
    ax.set_title("SplatTalk ablations (this run)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(out, CHART) as tmp:
        fig.savefig(tmp, format="png", metadata={"Software": CHART_SOFTWARE})
    plt.close(fig)


def run(
    params: AblateParams,
    sampler: str,
    repo: Path,
    markdown_out: Path,
    chart_out: Path,
    report_only: bool = False,
    experiments: Sequence[str] = (),
) -> dict[str, dict[str, dict[str, Any]]]:
    """Queue and run the grid (unless `report_only`), then write the tables and the chart;
    with `experiments` (report-only), those experiments' instead of the grid's."""
    if experiments and not report_only:
        raise InputError("--experiments", "names experiments to report: use it with --report-only")
    distinct_outputs(markdown_out, chart_out)
    TABLES.check(Path(markdown_out))  # before any experiment: a path not ours fails at once
    CHART.check(Path(chart_out))
    timer = StageTimer("ablate", "experiments")
    grid = variants(params)
    if not (Path(repo) / ".git").exists() or not (Path(repo) / "dvc.yaml").is_file():
        raise InputError(repo, "not a git repository with a dvc.yaml (ablate runs DVC experiments)")
    failure = None if report_only else queue_and_run(grid, Path(repo), params.jobs)
    names = list(experiments) or [v.name for v in grid]
    show = json.loads(dvc(["exp", "show", "--json"], Path(repo)))
    results = experiment_metrics(show, experiments)
    results = {name: results[name] for name in names if name in results}
    if not results:
        if failure:
            raise InputError(repo, failure)
        wanted = ", ".join(experiments) if experiments else "ablate-"
        raise InputError(repo, f"no {wanted} experiments to report (run `splattalk ablate`)")
    text = render_named(names, results) if experiments else render(grid, results, sampler)
    with atomic_path(markdown_out, TABLES) as tmp:
        tmp.write_text(text)
    bar_chart(names, results, chart_out)
    missing = [name for name in names if name not in results]
    timer.summary(len(results), extra=f"-> {markdown_out}, {chart_out}")
    if failure:
        raise InputError(repo, failure)
    if missing:
        raise InputError(repo, f"no results for {', '.join(missing)} (see `dvc queue logs <name>`)")
    return results
