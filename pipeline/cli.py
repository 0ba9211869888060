"""The `splattalk` command-line app: one sub-command per pipeline stage.

Each command parses its options, reads its params from `params.yaml` (`--params` for another
file) and calls its stage's `run` (`pipeline.stages.<command>`); nothing here changes an
output. Most commands read one section, named after the command; `select-tokens`,
`evaluate` and `ablate` also read the top-level `sampler`, `answer` and `ask` read
`lora.enabled`, `finetune` reads `lora` and `answer`, and `evaluate` reads `score`,
`answer`, `select_tokens.n_blocks` and `lora.enabled` (for its table row); `answer`,
`train-ae` and `train-splat` read `distributed.timeout_s` (their process group's). Params and the
overrides of them are checked on load (`pipeline.core.params`), `--device` before the command
runs; `profile` checks a whole profile against `params_classes`, every section's dataclass.
Bad input (an `InputError`, or an OS error on a path such as an unwritable or full output
folder) becomes a one-line message and exit status 2.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, TypeVar

import typer

from pipeline.core.errors import InputError
from pipeline.core.params import DEFAULT_PARAMS

app = typer.Typer(
    help="SplatTalk: 3D question answering from posed RGB images. One command per stage.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)

F = TypeVar("F", bound=Callable[..., object])

ParamsOption = Annotated[
    Path, typer.Option("--params", help="params file; the command reads its own section")
]
DeviceOption = Annotated[
    str, typer.Option("--device", help="auto (CUDA when present) | cpu | cuda | cuda:N")
]
SeedOption = Annotated[  # text, checked with the params section (a bad one is a one-line error)
    str | None,
    typer.Option("--seed", metavar="INTEGER", help="override the seed of this stage's params"),
]
PruneOption = Annotated[
    bool,
    typer.Option(
        "--prune", help="remove finished outputs of scenes absent from the inputs (kept by default)"
    ),
]


def os_error_line(err: OSError) -> str | None:
    """`<file>: <problem>` for an OS error on a path (unwritable or full output folder, ...);
    None for an OS error without a file name, which is not about a path the user gave."""
    if err.filename is None:
        return None
    problem = (err.strerror or str(err)).lower()  # "permission denied", "no space left on ..."
    return f"{err.filename}: {problem}"


def stage_command(name: str) -> Callable[[F], F]:
    """Register a stage command whose `InputError`s, and OS errors on a path, print as one
    line and exit with status 2; its `--device`, when it has one, is checked before anything
    runs."""

    def decorate(fn: F) -> F:
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            try:
                if "device" in kwargs:
                    from pipeline.core.distributed import resolve_device

                    resolve_device(kwargs["device"])
                return fn(*args, **kwargs)
            except InputError as err:
                typer.echo(f"splattalk {name}: error: {err}", err=True)
                sys.exit(2)
            except OSError as err:
                line = os_error_line(err)
                if line is None:
                    raise
                typer.echo(f"splattalk {name}: error: {line}", err=True)
                sys.exit(2)

        app.command(name)(wrapper)
        return fn

    return decorate


@stage_command("synth")
def synth_command(
    out: Annotated[
        Path, typer.Option(help="the folder written: scenes/, qa/, splits/ (or disabled.json)")
    ] = Path("data/synth"),
    params_file: ParamsOption = DEFAULT_PARAMS,
    seed: SeedOption = None,
) -> None:
    """Procedural rooms in the ScanNet export layout, with ScanQA/SQA3D/MSQA questions."""
    from pipeline.artifacts.user_data import DataRoots
    from pipeline.core.params import load_section, load_top_level
    from pipeline.stages import synth

    params = load_section(synth.SynthParams, "synth", params_file, {"seed": seed})
    synth.run_stage(params, load_top_level(DataRoots, params_file), out, params_file)


@stage_command("index-scans")
def index_scans_command(
    scenes_root: Annotated[
        Path,
        typer.Option(
            help="a folder of scene folders: <scene>/<scene>.sens (ScanNet's download) or the "
            "export layout (color/ depth/ pose/ intrinsic/)"
        ),
    ] = Path("data/synth/scenes"),
    splits_root: Annotated[
        Path | None,
        typer.Option(help="ScanNet's split files: index the scenes params [scenes] selects"),
    ] = None,
    out: Annotated[Path, typer.Option(help="the scan manifest written")] = Path("data/scans.json"),
    params_file: ParamsOption = DEFAULT_PARAMS,
) -> None:
    """The scan manifest: each selected scan's layout, size, mtime, frames and header digest."""
    from pipeline.artifacts.user_data import SceneSelection
    from pipeline.core.params import load_section
    from pipeline.stages import index_scans

    selection = load_section(SceneSelection, "scenes", params_file)
    index_scans.run(selection, scenes_root, out, splits_root)


@stage_command("sample-frames")
def sample_frames_command(
    scans: Annotated[
        Path | None,
        typer.Option(help="the scan manifest index-scans wrote [default: data/scans.json]"),
    ] = None,
    scenes_root: Annotated[
        Path | None,
        typer.Option(help="instead of --scans: every scene folder here, indexed in memory"),
    ] = None,
    out: Annotated[Path, typer.Option(help="where <scene>.zarr view stores are written")] = Path(
        "data/views"
    ),
    scene: Annotated[str | None, typer.Option(help="process only this scene")] = None,
    workers: Annotated[
        int | None,
        typer.Option(help="processes decoding a scene's frames [default: sample_frames.workers]"),
    ] = None,
    prune: PruneOption = False,
    params_file: ParamsOption = DEFAULT_PARAMS,
    seed: SeedOption = None,
) -> None:
    """F frames per scene, uniform over frames with a finite pose, into `<out>/<scene>.zarr`."""
    from pipeline.artifacts.scan_manifest import read_manifest
    from pipeline.core.params import load_section
    from pipeline.stages import sample_frames

    params = load_section(
        sample_frames.SampleFramesParams, "sample_frames", params_file, {"seed": seed}
    )
    if scans is not None and scenes_root is not None:
        raise InputError(scans, "give --scans or --scenes-root, not both")
    source = scenes_root or read_manifest(scans or Path("data/scans.json"))
    workers = workers or params.workers
    sample_frames.run(params, source, out, only_scene=scene, prune=prune, workers=workers)


@stage_command("make-tiny-vlm")
def make_tiny_vlm_command(
    corpus: Annotated[
        Path, typer.Option(help="QA text for the tokenizer: a folder of JSON/JSONL/TXT, or a file")
    ] = Path("data/synth/qa"),
    out: Annotated[Path, typer.Option(help="where the model directory is written")] = Path(
        "data/models/tiny-llava-ov"
    ),
    params_file: ParamsOption = DEFAULT_PARAMS,
    seed: SeedOption = None,
) -> None:
    """A random tiny LLaVA-OneVision (the real 27x27 token grid), tokenizer trained in code."""
    from pipeline.core.params import load_section
    from pipeline.stages import make_tiny_vlm

    params = load_section(make_tiny_vlm.TinyVLMParams, "make_tiny_vlm", params_file, {"seed": seed})
    make_tiny_vlm.run(params, corpus, out)


@stage_command("pretrain-tiny-vlm")
def pretrain_tiny_vlm_command(
    out: Annotated[Path, typer.Option(help="where the trained model directory is written")] = Path(
        "data/models/tiny-llava-ov-2d"
    ),
    metrics: Annotated[Path, typer.Option(help="the metrics JSON file")] = Path(
        "reports/pretrain_tiny_vlm/metrics.json"
    ),
    params_file: ParamsOption = DEFAULT_PARAMS,
    seed: SeedOption = None,
) -> None:
    """Train the tiny LLaVA-OneVision on 2D captions and questions of its own synthetic rooms."""
    from pipeline.core.params import load_section
    from pipeline.stages import pretrain_tiny_vlm
    from pipeline.synth.params import SynthParams
    from pipeline.vlm.tiny import TinyVLMParams

    params = load_section(
        pretrain_tiny_vlm.PretrainTinyVLMParams, "pretrain_tiny_vlm", params_file, {"seed": seed}
    )
    widths = load_section(TinyVLMParams, "make_tiny_vlm", params_file)
    synth = load_section(SynthParams, "synth", params_file)
    pretrain_tiny_vlm.run(params, widths, synth, out, metrics)


ScansOption = Annotated[
    Path, typer.Option(help="the scan manifest index-scans wrote (frames are decoded from it)")
]


@stage_command("extract-tokens")
def extract_tokens_command(
    views: Annotated[Path, typer.Option(help="a folder of <scene>.zarr view stores")] = Path(
        "data/views"
    ),
    scans: ScansOption = Path("data/scans.json"),
    out: Annotated[Path, typer.Option(help="where <scene>.zarr token stores are written")] = Path(
        "data/tokens"
    ),
    model: Annotated[
        str | None, typer.Option(help="model directory or hub id (default: the params' model)")
    ] = None,
    scene: Annotated[str | None, typer.Option(help="process only this scene")] = None,
    params_file: ParamsOption = DEFAULT_PARAMS,
    device: DeviceOption = "auto",
    prune: PruneOption = False,
) -> None:
    """LLaVA-OneVision's visual tokens [S, 729, D] of the token sample (`extract_tokens.frames`
    per scene); resumable; sharded under torchrun."""
    from pipeline.core.params import load_section
    from pipeline.stages import extract_tokens
    from pipeline.vlm.extraction import ExtractTokensParams

    params = load_section(ExtractTokensParams, "extract_tokens", params_file, {"model": model})
    extract_tokens.run(params, views, scans, out, device=device, only_scene=scene, prune=prune)


@stage_command("train-ae")
def train_ae_command(
    tokens: Annotated[Path, typer.Option(help="a folder of <scene>.zarr token stores")] = Path(
        "data/tokens"
    ),
    out: Annotated[
        Path, typer.Option(help="where model.safetensors, config.json, metrics.json go")
    ] = Path("data/ae"),
    split: Annotated[
        Path | None, typer.Option(help="a ScanNet split file: train only on the scenes it lists")
    ] = None,
    live: Annotated[Path, typer.Option(help="dvclive folder for the loss curves")] = Path(
        "reports/train_ae"
    ),
    params_file: ParamsOption = DEFAULT_PARAMS,
    device: DeviceOption = "auto",
    seed: SeedOption = None,
) -> None:
    """One autoencoder over the training scenes' tokens: D -> C on the unit sphere -> D (or
    the released one, when `released.autoencoder_pth` names it)."""
    from pipeline.artifacts.released import ReleasedParams
    from pipeline.artifacts.user_data import SceneSelection
    from pipeline.core.distributed import DistributedParams
    from pipeline.core.params import load_section
    from pipeline.stages import train_ae

    params = load_section(train_ae.TrainAEParams, "train_ae", params_file, {"seed": seed})
    skip = load_section(SceneSelection, "scenes", params_file).missing == "skip"
    released = load_section(ReleasedParams, "released", params_file).autoencoder
    timeout = load_section(DistributedParams, "distributed", params_file).timeout_s
    train_ae.run(params, tokens, out, split_file=split, live_dir=live, device=device,
                 skip_missing=skip, released=released, timeout_s=timeout)  # fmt: skip


@stage_command("encode-targets")
def encode_targets_command(
    views: Annotated[Path, typer.Option(help="a folder of <scene>.zarr view stores")] = Path(
        "data/views"
    ),
    scans: ScansOption = Path("data/scans.json"),
    ae: Annotated[Path, typer.Option(help="the autoencoder folder train-ae wrote")] = Path(
        "data/ae"
    ),
    out: Annotated[Path, typer.Option(help="where <scene>.zarr code stores are written")] = Path(
        "data/targets"
    ),
    params_file: ParamsOption = DEFAULT_PARAMS,
    device: DeviceOption = "auto",
    prune: PruneOption = False,
) -> None:
    """Every pool frame -> VLM tokens -> codes [F, 27, 27, C] on the unit sphere, in one pass
    (the language-field targets; the VLM is `extract_tokens.model`)."""
    from pipeline.core.params import load_section
    from pipeline.stages import encode_targets
    from pipeline.vlm.extraction import ExtractTokensParams

    params = load_section(encode_targets.EncodeTargetsParams, "encode_targets", params_file)
    vlm = load_section(ExtractTokensParams, "extract_tokens", params_file)
    encode_targets.run(params, views, scans, vlm.model, vlm.revision, vlm.dtype, ae, out,
                       device=device, prune=prune)  # fmt: skip


@stage_command("train-splat")
def train_splat_command(
    views: Annotated[Path, typer.Option(help="a folder of <scene>.zarr view stores")] = Path(
        "data/views"
    ),
    targets: Annotated[
        Path, typer.Option(help="a folder of <scene>.zarr code targets (encode-targets)")
    ] = Path("data/targets"),
    out: Annotated[Path, typer.Option(help="where model.safetensors + config.json go")] = Path(
        "data/splat"
    ),
    checkpoints: Annotated[
        Path, typer.Option(help="checkpoints for resuming (the last few are kept)")
    ] = Path("data/splat_checkpoints"),
    metrics: Annotated[Path, typer.Option(help="the metrics JSON file")] = Path(
        "reports/train_splat/metrics.json"
    ),
    live: Annotated[Path, typer.Option(help="the dvclive folder (per-step curves)")] = Path(
        "reports/train_splat/live"
    ),
    params_file: ParamsOption = DEFAULT_PARAMS,
    device: DeviceOption = "auto",
    seed: SeedOption = None,
) -> None:
    """Train the feed-forward splat model with a language head; resumable; DDP under torchrun
    (or adopt the released one, when `released.splattalk_ckpt` names it)."""
    from pipeline.artifacts.released import ImportCheckpointParams, ReleasedParams
    from pipeline.artifacts.user_data import SceneSelection
    from pipeline.core.distributed import DistributedParams
    from pipeline.core.params import load_section
    from pipeline.stages import train_splat

    params = load_section(train_splat.TrainSplatParams, "train_splat", params_file, {"seed": seed})
    path = load_section(ReleasedParams, "released", params_file).splattalk
    shapes = load_section(ImportCheckpointParams, "import_checkpoint", params_file)
    released = None if path is None else (path, shapes)
    skip = load_section(SceneSelection, "scenes", params_file).missing == "skip"
    timeout = load_section(DistributedParams, "distributed", params_file).timeout_s
    try:
        train_splat.run(params, views, targets, out, checkpoints, metrics, live, device=device,
                        released=released, skip_missing=skip, timeout_s=timeout)  # fmt: skip
    except train_splat.NonFiniteLoss as err:
        typer.echo(str(err), err=True)
        raise typer.Exit(1) from err


@stage_command("import-checkpoint")
def import_checkpoint_command(
    splattalk: Annotated[Path, typer.Option(help="the released SplatTalk Lightning .ckpt")],
    autoencoder: Annotated[
        Path, typer.Option(help="the released autoencoder best_ckpt.pth (nn.DataParallel)")
    ],
    out_splat: Annotated[Path, typer.Option(help="the 3D model folder to write")] = Path(
        "data/splat"
    ),
    out_ae: Annotated[Path, typer.Option(help="the autoencoder folder to write")] = Path("data/ae"),
    num_views: Annotated[
        int | None, typer.Option(help="cost-volume window, itself included (released: 16)")
    ] = None,
    force: Annotated[
        bool, typer.Option(help="replace models already in the output folders (kept as .bak<N>)")
    ] = False,
    params_file: ParamsOption = DEFAULT_PARAMS,
) -> None:
    """Convert the released checkpoints to our model folders (not a DAG stage; docs/released.md)."""
    from pipeline.core.params import load_section
    from pipeline.stages import import_checkpoint

    overrides = {"num_views": num_views}
    params = load_section(
        import_checkpoint.ImportCheckpointParams, "import_checkpoint", params_file, overrides
    )
    from pipeline.core.progress import console

    for backup in import_checkpoint.run(params, splattalk, autoencoder, out_splat, out_ae, force):
        console.print(f"import-checkpoint: the model replaced is kept in {backup}", highlight=False)


@stage_command("score")
def score_command(
    dataset: Annotated[str, typer.Option(help="scanqa | sqa3d | msqa")],
    predictions: Annotated[
        Path, typer.Option(help="JSONL: one object per line with question_id and the prediction")
    ],
    annotations: Annotated[
        Path,
        typer.Option(
            help="ScanQA's file, SQA3D's annotation file (v1_balanced_sqa_annotations_*) "
            "or MSQA's file"
        ),
    ],
    out: Annotated[Path, typer.Option(help="the metrics JSON file to write")],
    prediction_field: Annotated[
        str | None, typer.Option(help="the field holding the prediction (default: params')")
    ] = None,
    protocol: Annotated[
        str | None,
        typer.Option(help="leo | chatscene | scanqa: cleaning, EM rule, tokenizer (ScanQA/SQA3D)"),
    ] = None,
    judge: Annotated[
        str | None, typer.Option(help="MSQA's LLM-Match judge: model dir or hub id")
    ] = None,
    skip_bad_lines: Annotated[
        bool, typer.Option(help="skip lines that are not JSON objects (counted in the output)")
    ] = False,
    params_file: ParamsOption = DEFAULT_PARAMS,
    device: DeviceOption = "auto",
) -> None:
    """Metrics of a predictions JSONL against a benchmark's annotations (values x100, plus n)."""
    from pipeline.core.params import load_section
    from pipeline.stages import score

    overrides = {"prediction_field": prediction_field, "protocol": protocol, "judge": judge}
    params = load_section(score.ScoreParams, "score", params_file, overrides)
    score.run(params, dataset, predictions, annotations, out, skip_bad_lines, device)


@stage_command("export-gaussians")
def export_gaussians_command(
    views: Annotated[Path, typer.Option(help="a folder of <scene>.zarr view stores")] = Path(
        "data/views"
    ),
    splat: Annotated[Path, typer.Option(help="the trained model folder (train-splat)")] = Path(
        "data/splat"
    ),
    out: Annotated[Path, typer.Option(help="where <scene>.parquet + .ply are written")] = Path(
        "data/gaussians"
    ),
    previews: Annotated[Path, typer.Option(help="where the <scene>.png previews go")] = Path(
        "reports/previews"
    ),
    scene: Annotated[str | None, typer.Option(help="process only this scene")] = None,
    params_file: ParamsOption = DEFAULT_PARAMS,
    device: DeviceOption = "auto",
    prune: PruneOption = False,
) -> None:
    """Each scene's Gaussians (all its views as context) as Parquet + PLY, with a preview PNG."""
    from pipeline.core.params import load_section
    from pipeline.stages import export_gaussians

    params = load_section(export_gaussians.ExportGaussiansParams, "export_gaussians", params_file)
    export_gaussians.run(
        params, views, splat, out, previews, device=device, only_scene=scene, prune=prune
    )


@stage_command("select-tokens")
def select_tokens_command(
    gaussians: Annotated[Path, typer.Option(help="a folder of <scene>.parquet Gaussians")] = Path(
        "data/gaussians"
    ),
    tokens: Annotated[
        Path, typer.Option(help="a folder of <scene>.zarr token stores (the frames sampler)")
    ] = Path("data/tokens"),
    ae: Annotated[Path, typer.Option(help="the autoencoder folder (the entropy sampler)")] = Path(
        "data/ae"
    ),
    out: Annotated[Path, typer.Option(help="where <scene>.parquet selections are written")] = Path(
        "data/selected"
    ),
    sampler: Annotated[
        str | None,
        typer.Option(help="entropy | fps | random | density | frames (default: params' sampler)"),
    ] = None,
    scene: Annotated[str | None, typer.Option(help="process only this scene")] = None,
    prune: PruneOption = False,
    params_file: ParamsOption = DEFAULT_PARAMS,
    device: DeviceOption = "auto",
    seed: SeedOption = None,
) -> None:
    """The K = min(n_blocks, N // 729) x 729 tokens of each scene, by the top-level `sampler`."""
    from pipeline.artifacts.selected import read_sampler
    from pipeline.core.params import load_section
    from pipeline.stages import select_tokens

    params = load_section(
        select_tokens.SelectTokensParams, "select_tokens", params_file, {"seed": seed}
    )
    sampler = read_sampler(params_file, sampler)
    select_tokens.run(
        params, sampler, gaussians, tokens, ae, out, device=device, only_scene=scene, prune=prune
    )


@stage_command("answer")
def answer_command(
    qa: Annotated[Path, typer.Option(help="folder of QA files")] = Path("data/synth/qa"),
    selected: Annotated[Path, typer.Option(help="<scene>.parquet selected tokens")] = Path(
        "data/selected"
    ),
    gaussians: Annotated[Path, typer.Option(help="<scene>.parquet Gaussians")] = Path(
        "data/gaussians"
    ),
    ae: Annotated[Path, typer.Option(help="autoencoder directory")] = Path("data/ae"),
    tokens: Annotated[Path, typer.Option(help="token stores (frames baseline)")] = Path(
        "data/tokens"
    ),
    lora_dir: Annotated[
        Path, typer.Option("--lora", help="LoRA adapter (used when lora.enabled)")
    ] = Path("data/lora"),
    out: Annotated[Path, typer.Option(help="where <dataset>.jsonl are written")] = Path(
        "data/answers"
    ),
    params_file: ParamsOption = DEFAULT_PARAMS,
    device: DeviceOption = "auto",
) -> None:
    """Answer each dataset's questions from the selected 3D tokens; sharded under torchrun."""
    from pipeline.core.distributed import DistributedParams
    from pipeline.core.params import load_section
    from pipeline.stages import answer
    from pipeline.vlm.answerer import AnswerParams
    from pipeline.vlm.lora import LoraParams
    from pipeline.vlm.prompting import SceneInputs

    params = load_section(AnswerParams, "answer", params_file)
    lora = load_section(LoraParams, "lora", params_file)
    answer.run(
        params,
        qa,
        SceneInputs(selected, gaussians, ae, tokens),
        out,
        device=device,
        lora_dir=lora_dir if lora.enabled else None,
        timeout_s=load_section(DistributedParams, "distributed", params_file).timeout_s,
    )


@stage_command("finetune")
def finetune_command(
    qa: Annotated[Path, typer.Option(help="folder of QA files")] = Path("data/synth/qa"),
    selected: Annotated[Path, typer.Option(help="selected tokens")] = Path("data/selected"),
    gaussians: Annotated[Path, typer.Option(help="Gaussians")] = Path("data/gaussians"),
    ae: Annotated[Path, typer.Option(help="autoencoder directory")] = Path("data/ae"),
    tokens: Annotated[Path, typer.Option(help="token stores (frames baseline)")] = Path(
        "data/tokens"
    ),
    out: Annotated[Path, typer.Option(help="where the adapter is written")] = Path("data/lora"),
    params_file: ParamsOption = DEFAULT_PARAMS,
    device: DeviceOption = "auto",
    seed: SeedOption = None,
) -> None:
    """LoRA on the LLM, trained on the training questions with the same 3D tokens."""
    from pipeline.core.params import load_section
    from pipeline.stages import finetune
    from pipeline.vlm.answerer import AnswerParams
    from pipeline.vlm.lora import LoraParams
    from pipeline.vlm.prompting import SceneInputs

    lora = load_section(LoraParams, "lora", params_file, {"seed": seed})
    params = load_section(AnswerParams, "answer", params_file)
    inputs = SceneInputs(selected, gaussians, ae, tokens)
    finetune.run(lora, params, qa, inputs, out, device=device)


@stage_command("evaluate")
def evaluate_command(
    qa: Annotated[Path, typer.Option(help="folder of QA files (the annotations)")] = Path(
        "data/synth/qa"
    ),
    answers: Annotated[Path, typer.Option(help="where <dataset>.jsonl answers are")] = Path(
        "data/answers"
    ),
    selected: Annotated[Path, typer.Option(help="selected tokens (blocks per scene)")] = Path(
        "data/selected"
    ),
    metrics: Annotated[Path, typer.Option(help="where <dataset>.json metrics are written")] = Path(
        "reports/metrics"
    ),
    tables: Annotated[Path, typer.Option(help="the Markdown tables file")] = Path(
        "reports/tables.md"
    ),
    splat: Annotated[Path, typer.Option(help="the 3D model (its train_scenes.txt)")] = Path(
        "data/splat"
    ),
    lora: Annotated[Path, typer.Option(help="the LoRA folder (its train_scenes.txt)")] = Path(
        "data/lora"
    ),
    params_file: ParamsOption = DEFAULT_PARAMS,
    device: DeviceOption = "auto",
) -> None:
    """Score every answered dataset; write DVC metrics and the paper's Tables 1 and 2."""
    from pipeline.artifacts.selected import read_sampler
    from pipeline.core.params import load_section
    from pipeline.metrics.score import ScoreParams
    from pipeline.metrics.tables import RunSettings
    from pipeline.selection.params import SelectTokensParams
    from pipeline.stages import evaluate
    from pipeline.vlm.answerer import AnswerParams
    from pipeline.vlm.lora import LoraParams

    answer_params = load_section(AnswerParams, "answer", params_file)
    settings = RunSettings(
        model=answer_params.model,
        sampler=read_sampler(params_file),
        n_blocks=load_section(SelectTokensParams, "select_tokens", params_file).n_blocks,
        lora=load_section(LoraParams, "lora", params_file).enabled,
    )
    evaluate.run(
        load_section(ScoreParams, "score", params_file),
        answer_params.benchmarks,
        settings,
        qa,
        answers,
        selected,
        metrics,
        tables,
        device=device,
        blind=answer_params.blind,
        models={"3D model": splat, "LoRA": lora},
    )


@stage_command("ablate")
def ablate_command(
    repo: Annotated[Path, typer.Option(help="the project's git + DVC repository")] = Path("."),
    markdown: Annotated[Path, typer.Option(help="the ablation tables")] = Path(
        "reports/ablations.md"
    ),
    chart: Annotated[Path, typer.Option(help="the bar chart PNG")] = Path("reports/ablations.png"),
    report_only: Annotated[
        bool, typer.Option(help="only rewrite the tables from the experiments already run")
    ] = False,
    experiments: Annotated[
        list[str] | None,
        typer.Option(
            "--experiments",
            metavar="NAME",
            help="with --report-only: tabulate these experiments (repeat the option; "
            "default the ablate-* ones)",
        ),
    ] = None,
    params_file: ParamsOption = DEFAULT_PARAMS,
) -> None:
    """Run the sampler and token-count ablations as DVC experiments; write their tables."""
    from pipeline.artifacts.selected import read_sampler
    from pipeline.core.params import load_section
    from pipeline.stages import ablate

    params = load_section(ablate.AblateParams, "ablate", params_file)
    sampler = read_sampler(params_file)
    ablate.run(
        params, sampler, repo, markdown, chart, report_only=report_only,
        experiments=experiments or (),
    )  # fmt: skip


def params_classes() -> tuple[dict[str, type], tuple[type, ...]]:
    """(each section of a params file -> the params dataclass its commands read it with; the
    dataclasses of the top-level keys): what a whole params file must pass. Here, since the
    CLI imports every stage (a stage imports no other stage)."""
    from pipeline.artifacts.released import ImportCheckpointParams, ReleasedParams
    from pipeline.artifacts.selected import SamplerParam
    from pipeline.artifacts.user_data import DataRoots, SceneSelection
    from pipeline.core.distributed import DistributedParams
    from pipeline.metrics.score import ScoreParams
    from pipeline.stages import (
        ablate,
        encode_targets,
        export_gaussians,
        pretrain_tiny_vlm,
        sample_frames,
        select_tokens,
        train_ae,
        train_splat,
    )
    from pipeline.synth.params import SynthParams
    from pipeline.vlm.answerer import AnswerParams
    from pipeline.vlm.extraction import ExtractTokensParams
    from pipeline.vlm.lora import LoraParams
    from pipeline.vlm.tiny import TinyVLMParams

    sections = {
        "scenes": SceneSelection,
        "synth": SynthParams,
        "sample_frames": sample_frames.SampleFramesParams,
        "make_tiny_vlm": TinyVLMParams,
        "pretrain_tiny_vlm": pretrain_tiny_vlm.PretrainTinyVLMParams,
        "extract_tokens": ExtractTokensParams,
        "train_ae": train_ae.TrainAEParams,
        "encode_targets": encode_targets.EncodeTargetsParams,
        "score": ScoreParams,
        "export_gaussians": export_gaussians.ExportGaussiansParams,
        "select_tokens": select_tokens.SelectTokensParams,
        "answer": AnswerParams,
        "lora": LoraParams,
        "train_splat": train_splat.TrainSplatParams,
        "released": ReleasedParams,
        "import_checkpoint": ImportCheckpointParams,
        "ablate": ablate.AblateParams,
        "distributed": DistributedParams,
    }
    return sections, (DataRoots, SamplerParam)


def check_params_file(path: Path) -> None:
    """Check every section and top-level key of params file `path` (`params_classes`)."""
    from pipeline.core.params import check_complete

    check_complete(path, *params_classes())


@stage_command("profile")
def profile_command(
    name: Annotated[str, typer.Argument(help="a profile of profiles/: demo, paper, paper-0.5b")],
    profiles: Annotated[Path, typer.Option(help="the folder of profiles")] = Path("profiles"),
    params_file: Annotated[
        Path, typer.Option("--params", help="the params file written")
    ] = DEFAULT_PARAMS,
    force: Annotated[
        bool,
        typer.Option(help="replace a params file holding edits in no profile (kept as .bak<N>)"),
    ] = False,
) -> None:
    """Make params.yaml the profile NAME (profiles/NAME.yaml), checked whole, then `dvc repro`
    runs it; --force keeps the file replaced as params.yaml.bak<N>."""
    from pipeline.stages import profile

    typer.echo(profile.run(name, check_params_file, profiles, params_file, force))


@stage_command("ask")
def ask_command(
    question: Annotated[str, typer.Argument(help="the question")],
    scene: Annotated[str, typer.Option(help="a processed scene id")],
    near: Annotated[str | None, typer.Option(help="x,y,z centre of a ball (metres)")] = None,
    radius: Annotated[float | None, typer.Option(help="ball radius (metres)")] = None,
    box: Annotated[str | None, typer.Option(help="x0,y0,z0,x1,y1,z1")] = None,
    instruction: Annotated[str, typer.Option(help="text after the question")] = "",
    selected: Annotated[Path, typer.Option(help="selected tokens")] = Path("data/selected"),
    gaussians: Annotated[Path, typer.Option(help="Gaussians")] = Path("data/gaussians"),
    ae: Annotated[Path, typer.Option(help="autoencoder directory")] = Path("data/ae"),
    tokens: Annotated[Path, typer.Option(help="token stores (frames baseline)")] = Path(
        "data/tokens"
    ),
    lora_dir: Annotated[Path, typer.Option("--lora", help="LoRA adapter")] = Path("data/lora"),
    params_file: ParamsOption = DEFAULT_PARAMS,
    device: DeviceOption = "auto",
) -> None:
    """Answer one question about a processed scene (optionally only about a region of it)."""
    from pipeline.core.distributed import device_for_rank
    from pipeline.core.params import load_section
    from pipeline.stages import ask
    from pipeline.vlm.answerer import AnswerParams, load_answerer
    from pipeline.vlm.lora import LoraParams
    from pipeline.vlm.prompting import SceneInputs

    params = load_section(AnswerParams, "answer", params_file)
    lora = load_section(LoraParams, "lora", params_file)
    region = ask.parse_region(near, radius, box)
    answerer = load_answerer(
        params,
        SceneInputs(selected, gaussians, ae, tokens),
        device_for_rank(device),
        lora_dir if lora.enabled else None,
    )
    reply = ask.ask(answerer, scene, question, region, instruction)
    typer.echo(reply.answer)
    typer.echo(reply.visual.summary(), err=True)  # stdout stays the bare answer


if __name__ == "__main__":
    app()
