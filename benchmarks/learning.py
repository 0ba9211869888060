"""Does the pipeline learn? Held-out EM@1 per ScanQA question type for blind, majority,
the 2D `frames` baseline (also on its tokens through the autoencoder) and SplatTalk zero-shot
(entropy / fps / random / density, 1 vs all blocks); the lift probe (`lift_probe.py`: what a
linear probe of the 2D tokens reads from the decoded Gaussians, no LLM involved); and the 3D
model's depth abs-rel and PSNR on held-out views against baselines. `--pictures DIR` writes a
held-out room's preview and its top-down picture (`room_pictures.py`) there.

Runs the real stages (`python -m pipeline.cli ...`) on the learning profile into `--work`;
each stage skips what is already done, so a second run reuses the cached stages. The tiny
VLM comes from `--vlm` (a `pretrain-tiny-vlm` output; default the shipped model the profile
names) or is trained there when missing.

    python benchmarks/learning.py                        # profiles/learn.yaml + its VLM
    python benchmarks/learning.py --vlm DIR --work DIR2  # another trained VLM, another work dir
    python benchmarks/learning.py --pictures docs/images  # the README's pictures
"""

from __future__ import annotations

import argparse
import collections
import json
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
import yaml
from lift_probe import lift_rows, lift_table, read_scene
from room_pictures import top_down

from pipeline.artifacts.gaussians import read_parquet
from pipeline.artifacts.qa import read_dataset
from pipeline.artifacts.splits import read_split
from pipeline.artifacts.tokens import create_tokens, open_tokens, read_frames
from pipeline.autoencoder.model import WEIGHTS as AE_WEIGHTS
from pipeline.autoencoder.model import load_autoencoder
from pipeline.core.fingerprint import fingerprint, identity, is_done, stamp_store
from pipeline.freesplat.data import open_scene
from pipeline.freesplat.heldout import Baseline, scene_geometry
from pipeline.freesplat.model import FreeSplat, load_model, with_fusion_thresholds
from pipeline.metrics.cleaning import clean_answer
from pipeline.metrics.matching import refined_match
from pipeline.vlm.pretrain import question_type

SAMPLERS = ("entropy", "fps", "random", "density")
ALL_BLOCKS = 44  # the paper's 32,076 tokens; a scene with fewer Gaussians gives all it has
TYPES = ("colour", "counting", "existence", "spatial", "all")


def stage(*args: str, log: Path | None = None) -> None:
    """One pipeline command, as `splattalk` runs it; a failure stops the benchmark. With
    `log`, its output goes to that file (runs side by side would interleave theirs)."""
    print("$ splattalk", " ".join(args), flush=True)
    command = [sys.executable, "-m", "pipeline.cli", *args]
    start = time.time()
    if log is None:
        subprocess.run(command, check=True)
    else:
        log.parent.mkdir(parents=True, exist_ok=True)
        with log.open("w") as out:
            done = subprocess.run(command, stdout=out, stderr=subprocess.STDOUT)
        if done.returncode:
            sys.exit(f"splattalk {args[0]} failed (exit {done.returncode}): see {log}")
    print(f"  {args[0]}: {time.time() - start:.0f} s", flush=True)


def variant(profile: dict, work: Path, name: str, sampler: str, n_blocks: int,
            blind: bool = False) -> Path:
    """A params file: the profile with this sampler and block count (and `answer.blind`)."""
    params = json.loads(json.dumps(profile))
    params["sampler"] = sampler
    params["select_tokens"]["n_blocks"] = n_blocks
    params["answer"]["blind"] = blind
    path = work / "params" / f"{name}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def autoencoded_tokens(tokens: Path, ae_dir: Path, scenes: list[str], out: Path) -> None:
    """`out/<scene>.zarr`: the scenes' token stores with every token through the autoencoder,
    decode(encode(t)). The 2D baseline on them shows what the C-d sphere keeps of what the LLM
    reads, apart from the 3D model. A store already stamped for these inputs is kept."""
    ae = load_autoencoder(ae_dir).eval()
    for scene in scenes:
        source, target = tokens / f"{scene}.zarr", out / f"{scene}.zarr"
        stamp = fingerprint("autoencoded", identity(source), identity(ae_dir / AE_WEIGHTS))
        if is_done(target, stamp):
            continue
        store = open_tokens(source)
        x = torch.from_numpy(read_frames(store, slice(None)).astype(np.float32))
        with torch.no_grad():
            y = ae(x.reshape(-1, x.shape[-1]))[1].reshape(x.shape)  # (codes, reconstruction)
        array = create_tokens(target, *x.shape, store.frame_ids, dict(store.attrs), "zstd", 1)
        array[...] = y.numpy().astype(np.float16)
        stamp_store(target, stamp)


def em_by_type(records: list[tuple[str, str, list[str]]]) -> dict[str, float]:
    """EM@1 (LEO cleaning, exact match with any answer) per question type and overall."""
    hits: dict[str, list[bool]] = collections.defaultdict(list)
    for question, prediction, answers in records:
        ok = refined_match(clean_answer(prediction), [clean_answer(a) for a in answers])[0]
        hits[question_type(question)].append(ok)
        hits["all"].append(ok)
    return {t: round(100 * float(np.mean(hits[t])), 1) if hits[t] else float("nan") for t in TYPES}


def answers_em(path: Path) -> dict[str, float]:
    lines = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return em_by_type([(x["question"], x["prediction"], x["answers"]) for x in lines])


def majority_em(qa: Path, split: str) -> dict[str, float]:
    """Per question type, the commonest first answer of the training split's questions."""
    common: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    for q in read_dataset("scanqa", qa, "train", {}):
        common[question_type(q.text)][q.answers[0]] += 1
    records = []
    for q in read_dataset("scanqa", qa, split, {}):
        guess = common[question_type(q.text)].most_common(1)
        records.append((q.text, guess[0][0] if guess else "", list(q.answers)))
    return em_by_type(records)


def geometry(views: Path, targets: Path, splat: Path, scenes: list[str],
             train_scenes: list[str], export: dict) -> dict[str, dict[str, float]]:
    """Depth abs-rel and PSNR on the non-context views of held-out scenes, rendered from
    their context views with export-gaussians' fusion thresholds (`export`: the profile's
    section): the trained model, the same architecture untrained (its seed-0
    initialisation) and the constant baselines (`pipeline.freesplat.heldout`)."""
    trained = load_model(splat).eval()
    torch.manual_seed(0)
    untrained = FreeSplat(trained.cfg).eval()
    for model in (trained, untrained):
        with_fusion_thresholds(model, export.get("fusion_rel_threshold"),
                               export.get("fusion_abs_threshold"))
    store = {s: open_scene(views / f"{s}.zarr", targets / f"{s}.zarr")
             for s in (*train_scenes, *scenes)}
    baseline = Baseline.of([store[s] for s in train_scenes])
    rows: dict[str, dict[str, list[float]]] = collections.defaultdict(
        lambda: {"abs_rel": [], "psnr": []})
    for scene_id in scenes:
        for name, model in (("trained", trained), ("untrained", untrained)):
            result = scene_geometry(model, store[scene_id], baseline)
            for metric, value in result["model"].items():
                rows[name][metric].append(value)
        for metric, value in result["constant"].items():
            rows["constant"][metric].append(value)
    return {k: {m: round(float(np.mean(v)), 4) for m, v in r.items()} for k, r in rows.items()}


def table(rows: dict[str, dict[str, float]], n_questions: int, n_scenes: int) -> str:
    head = (f"| held-out EM@1 ({n_questions} ScanQA-format questions, {n_scenes} val scenes) "
            "| colour | counting | existence | spatial | overall |\n|---|---|---|---|---|---|\n")
    return head + "".join(f"| {name} | " + " | ".join(f"{r[t]:.1f}" for t in TYPES) + " |\n"
                          for name, r in rows.items())


def geometry_table(geo: dict[str, dict[str, float]]) -> str:
    names = {"trained": "train-splat model", "untrained": "same model, untrained",
             "constant": "constant depth (train median) / mean colour"}
    return ("| held-out non-context views | depth abs-rel | PSNR dB |\n|---|---|---|\n"
            + "".join(f"| {names[k]} | {v['abs_rel']:.3f} | {v['psnr']:.2f} |\n"
                      for k, v in geo.items()))


def pictures(work: Path, scene_id: str, out: Path) -> None:
    """`out/learning_preview.png` (export-gaussians' preview of the room) and
    `out/learning_top_down.png` (its Gaussians from above beside the scene graph)."""
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(work / "previews" / f"{scene_id}.png", out / "learning_preview.png")
    fields = read_parquet(work / "gaussians" / f"{scene_id}.parquet", ["means", "colors"])
    scene, _ = read_scene(work / "scenes", scene_id)
    top_down(fields["means"], fields["colors"], scene).save(out / "learning_top_down.png")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--params", type=Path, default=Path("profiles/learn.yaml"))
    ap.add_argument("--work", type=Path, default=Path("benchmarks/out/learning"))
    ap.add_argument("--vlm", type=Path, default=None,
                    help="a trained tiny VLM (default: the profile's extract_tokens.model, "
                         "the shipped models/tiny-llava-ov-2d; trained into it when missing)")
    ap.add_argument("--out", type=Path, default=None, help="write the tables (markdown) here")
    ap.add_argument("--pictures", type=Path, default=None,
                    help="write the first held-out room's preview and top-down picture here")
    ap.add_argument("--jobs", type=int, default=2,
                    help="select + answer variants run side by side (one thread each)")
    args = ap.parse_args()
    t0 = time.time()
    w, p = args.work, str(args.params)
    profile = yaml.safe_load(args.params.read_text())
    vlm = args.vlm or Path(profile["extract_tokens"]["model"])
    if not (vlm / "config.json").is_file():
        stage("pretrain-tiny-vlm", "--params", p, "--out", str(vlm),
              "--metrics", str(w / "reports" / "pretrain_tiny_vlm.json"))
    profile["extract_tokens"]["model"] = profile["answer"]["model"] = str(vlm)
    base = variant(profile, w, "base", "entropy", profile["select_tokens"]["n_blocks"])
    b = str(base)
    if not (w / "splits" / "scannetv2_val.txt").is_file():
        stage("synth", "--params", b, "--out", str(w / "synth"))
        for name in ("scenes", "qa", "splits"):  # the layout the stages below read
            (w / name).symlink_to((w / "synth" / name).resolve())
    scans = str(w / "scans.json")
    stage("index-scans", "--params", b, "--scenes-root", str(w / "scenes"), "--splits-root",
          str(w / "splits"), "--out", scans)
    stage("sample-frames", "--params", b, "--scans", scans, "--out", str(w / "views"))
    stage("extract-tokens", "--params", b, "--views", str(w / "views"), "--scans", scans,
          "--out", str(w / "tokens"), "--model", str(vlm))
    train_ids = read_split(w / "splits" / "scannetv2_train.txt")
    val_ids = read_split(w / "splits" / "scannetv2_val.txt")
    if not (w / "ae" / "config.json").is_file():
        stage("train-ae", "--params", b, "--tokens", str(w / "tokens"), "--split",
              str(w / "splits" / "scannetv2_train.txt"), "--out", str(w / "ae"), "--live",
              str(w / "reports" / "train_ae"))
    stage("encode-targets", "--params", b, "--views", str(w / "views"), "--scans", scans,
          "--ae", str(w / "ae"), "--out", str(w / "targets"))
    train_views = w / "views_train"  # train-splat trains on every store here: train scenes
    train_views.mkdir(parents=True, exist_ok=True)
    for s in train_ids:
        link = train_views / f"{s}.zarr"
        if not link.exists():
            link.symlink_to((w / "views" / f"{s}.zarr").resolve())
    if not (w / "splat" / "config.json").is_file():
        stage("train-splat", "--params", b, "--views", str(train_views), "--targets",
              str(w / "targets"), "--out", str(w / "splat"), "--checkpoints",
              str(w / "splat_checkpoints"), "--metrics", str(w / "reports" / "train_splat.json"),
              "--live", str(w / "reports" / "train_splat"))
    stage("export-gaussians", "--params", b, "--views", str(w / "views"), "--splat",
          str(w / "splat"), "--out", str(w / "gaussians"), "--previews", str(w / "previews"))
    rows = {"majority answer per type (train split)": majority_em(w / "qa", "val")}
    n_blocks = profile["select_tokens"]["n_blocks"]
    runs = [("frames", n_blocks, f"2D baseline: frames ({n_blocks} frames x 729 tokens)")]
    runs += [(s, n_blocks, f"SplatTalk zero-shot, {s}, {n_blocks} blocks") for s in SAMPLERS]
    runs += [("entropy", 1, "SplatTalk zero-shot, entropy, 1 block"),
             ("entropy", ALL_BLOCKS, "SplatTalk zero-shot, entropy, all blocks")]

    def select_and_answer(sampler: str, blocks: int) -> None:
        key = f"{sampler}_{blocks}"
        # the frames run's answer stage also answers blind (answer.blind)
        params = str(variant(profile, w, key, sampler, blocks, blind=sampler == "frames"))
        stage("select-tokens", "--params", params, "--gaussians", str(w / "gaussians"),
              "--tokens", str(w / "tokens"), "--ae", str(w / "ae"), "--out",
              str(w / "selected" / key), log=w / "logs" / f"select_{key}.log")
        stage("answer", "--params", params, "--qa", str(w / "qa"), "--selected",
              str(w / "selected" / key), "--gaussians", str(w / "gaussians"), "--ae",
              str(w / "ae"), "--tokens", str(w / "tokens"), "--lora", str(w / "lora"), "--out",
              str(w / "answers" / key), log=w / "logs" / f"answer_{key}.log")

    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(lambda run: select_and_answer(run[0], run[1]), runs))
    # the 2D baseline again, its tokens through the autoencoder: the sphere's loss, if any
    autoencoded_tokens(w / "tokens", w / "ae", val_ids, w / "tokens_ae")
    key = f"frames_{n_blocks}"
    stage("answer", "--params", str(variant(profile, w, f"{key}_ae", "frames", n_blocks)),
          "--qa", str(w / "qa"), "--selected", str(w / "selected" / key), "--gaussians",
          str(w / "gaussians"), "--ae", str(w / "ae"), "--tokens", str(w / "tokens_ae"),
          "--lora", str(w / "lora"), "--out", str(w / "answers" / f"{key}_ae"),
          log=w / "logs" / f"answer_{key}_ae.log")
    for sampler, blocks, name in runs:
        answers = w / "answers" / f"{sampler}_{blocks}"
        if sampler == "frames":
            rows["blind: the same VLM, no visual tokens"] = answers_em(
                answers / "scanqa.blind.jsonl")
        rows[name] = answers_em(answers / "scanqa.jsonl")
        if sampler == "frames":
            rows["2D baseline, its tokens through the autoencoder"] = answers_em(
                w / "answers" / f"frames_{n_blocks}_ae" / "scanqa.jsonl")
    geo = geometry(w / "views", w / "targets", w / "splat", val_ids, train_ids,
                   profile["export_gaussians"])
    lift = lift_rows(w, train_ids, val_ids,
                     {f"{s} selection, {n_blocks} blocks": f"{s}_{n_blocks}" for s in SAMPLERS})
    if args.pictures:
        pictures(w, val_ids[0], args.pictures)
    n_q = len(read_dataset("scanqa", w / "qa", "val", {}))
    text = (table(rows, n_q, len(val_ids)) + "\n" + lift_table(lift, len(val_ids)) + "\n"
            + geometry_table(geo)
            + f"\n{time.time() - t0:.0f} s (this run, reusing what `--work` already held)\n")
    print(text)
    if args.out:
        args.out.write_text(text)


if __name__ == "__main__":
    main()
