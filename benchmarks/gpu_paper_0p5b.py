"""The paper-0.5b profile's DAG on synthetic scenes, every stage timed: one Markdown table.

For when a GPU is at hand (about 5-8 minutes on one H100): a few procedural rooms in the
ScanNet export layout (120 frames each) and a randomly initialised LLaVA-OneVision-0.5B of the
real config (`vlm.tiny.build_known`, no download) stand in for the user's ScanNet and model
directory; every other value is profiles/paper-0.5b.yaml (100 views at 32x32, C = 256, 44
blocks, the full-size FreeSplat with a random backbone, the released answer protocol), except
the training lengths (`--splat-steps`, `--ae-epochs`) and no pretrained weights (offline).
Each stage is its dvc.yaml command, `${...}` filled from the params, run in a work folder;
the table gives its wall time (model loading included) and what it wrote.

    python benchmarks/gpu_paper_0p5b.py --work /tmp/paper-0p5b --report paper_0p5b.md
    python benchmarks/gpu_paper_0p5b.py --small --work /tmp/s --report s.md   # CPU code path

`--small` keeps the code path with the demo's tiny model and widths, 2 scenes of 8 frames.
"""

from __future__ import annotations

import argparse
import copy
import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.stages import synth  # noqa: E402
from pipeline.stages.make_tiny_vlm import corpus_texts  # noqa: E402
from pipeline.vlm.checkpoints import save  # noqa: E402
from pipeline.vlm.tiny import TinyVLMParams, build, build_known  # noqa: E402

MODEL = "models/random-llava-ov"


def params_for(args: argparse.Namespace) -> dict:
    """profiles/paper-0.5b.yaml on the work folder's scenes and model, shortened as asked."""
    profiles = ROOT / "profiles"
    params = copy.deepcopy(yaml.safe_load((profiles / "paper-0.5b.yaml").read_text()))
    params |= {"scenes_root": "user/scenes", "qa_root": "user/qa", "splits_root": "user/splits"}
    for section, key in (("extract_tokens", "model"), ("answer", "model"), ("score", "judge")):
        params[section][key] = MODEL
    params["answer"]["files"] = {}  # synth's QA files: the released names, split val
    params["train_ae"]["epochs"] = args.ae_epochs
    splat = params["train_splat"]
    splat |= {"steps": args.splat_steps, "checkpoint_every": args.splat_steps,
              "scene_list": "user/qa/ScanQA_v1.0_train.json"}  # synth's training questions

    splat["model"]["pretrained"] = False
    params["distributed"]["launcher"] = ""  # one GPU (or the CPU with --small)
    if args.small:  # the demo's widths and sizes: the same code path on a CPU
        demo = yaml.safe_load((profiles / "demo.yaml").read_text())
        for section in ("train_ae", "sample_frames", "select_tokens", "export_gaussians"):
            params[section] = demo[section]
        params["train_ae"]["epochs"] = args.ae_epochs
        extra = {k: splat[k] for k in ("view_sampler", "cycle_momentum")}  # released training
        model = {k: splat["model"][k] for k in ("mode", "color_from_pixels")}  # released net
        params["train_splat"] = (
            demo["train_splat"] | extra | {"steps": args.splat_steps, "pct_start": 0.5}
        )
        params["train_splat"]["model"] = demo["train_splat"]["model"] | model
        params["train_splat"]["scene_list"] = splat["scene_list"]
        for section in ("extract_tokens", "answer"):  # float16 as released is for the GPU
            params[section]["dtype"] = "auto"
        params["sample_frames"]["count"] = 4
        params["answer"]["max_new_tokens"] = 4
    return params


def prepare(work: Path, args: argparse.Namespace) -> None:
    """The work folder: synthetic scenes, QA and splits under user/, the random model."""
    frames = 8 if args.small else 120
    small = synth.SynthParams(
        n_train_scenes=args.scenes - 1, n_val_scenes=1, frames_per_scene=frames,
        questions_per_scene=args.questions,
    )  # fmt: skip
    user = work / "user"
    synth.run(small, user / "scenes", user / "qa", user / "splits")
    texts = corpus_texts(user / "qa")
    model, processor = build(TinyVLMParams(), texts) if args.small else build_known("0.5b", texts)
    save(model, processor, work / MODEL)
    (work / "params.yaml").write_text(yaml.safe_dump(params_for(args), sort_keys=False))


def commands(params: dict) -> list[tuple[str, str]]:
    """(stage, command) of dvc.yaml, in order, with `${key.path}` filled from `params`."""

    def value(match: re.Match) -> str:
        node = params
        for part in match.group(1).split("."):
            node = node[part]
        return str(node)

    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    return [(name, re.sub(r"\$\{([^}]+)\}", value, s["cmd"])) for name, s in stages.items()]


def outputs(work: Path, stage: str) -> str:
    """What a stage left under data/ and reports/, in words."""
    folders = {
        "sample-frames": "views",
        "extract-tokens": "tokens",
        "encode-targets": "targets",
        "export-gaussians": "gaussians",
        "select-tokens": "selected",
        "answer": "answers",
    }
    if stage in folders:
        found = [
            p for p in (work / "data" / folders[stage]).iterdir() if not p.name.startswith(".")
        ]
        return f"{len(found)} files in data/{folders[stage]}"
    return ""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/splattalk-paper-0p5b"))
    parser.add_argument("--report", type=Path, default=Path("paper_0p5b.md"))
    parser.add_argument("--scenes", type=int, default=3, help="scenes (the last one is val)")
    parser.add_argument("--questions", type=int, default=2, help="per scene and format")
    parser.add_argument("--splat-steps", type=int, default=20)
    parser.add_argument("--ae-epochs", type=int, default=2)
    parser.add_argument("--small", action="store_true", help="tiny model and widths (CPU)")
    args = parser.parse_args()
    shutil.rmtree(args.work, ignore_errors=True)
    args.work.mkdir(parents=True)
    start = time.perf_counter()
    prepare(args.work, args)
    rows = [("(prepare: scenes, random model)", time.perf_counter() - start, "")]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
    }
    params = yaml.safe_load((args.work / "params.yaml").read_text())
    for stage, cmd in commands(params):
        begin = time.perf_counter()
        done = subprocess.run(
            cmd, shell=True, cwd=args.work, env=env, capture_output=True, text=True
        )
        seconds = time.perf_counter() - begin
        if done.returncode != 0:
            sys.exit(
                f"{stage} failed ({done.returncode}):\n{done.stdout[-2000:]}{done.stderr[-4000:]}"
            )
        rows.append((stage, seconds, outputs(args.work, stage)))
        print(f"{stage}: {seconds:.1f} s", flush=True)
    import torch

    device = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu"
    mode = "small (tiny model, demo widths)" if args.small else "random LLaVA-OV-0.5B, paper widths"
    lines = [
        f"# paper-0.5b profile, {args.scenes} synthetic scenes, {mode}, on {device}",
        "",
        f"train-splat {params['train_splat']['steps']} steps, train-ae "
        f"{params['train_ae']['epochs']} epochs, {params['sample_frames']['count']} views, "
        f"{params['select_tokens']['n_blocks']} blocks, max_new_tokens "
        f"{params['answer']['max_new_tokens']}.",
        "",
        "| stage | seconds | wrote |",
        "|---|---:|---|",
        *(f"| {name} | {seconds:.1f} | {wrote} |" for name, seconds, wrote in rows),
        f"| **total** | {sum(r[1] for r in rows):.1f} | |",
    ]
    args.report.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
