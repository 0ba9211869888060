"""At ScanNet's size: the paper profile's path on full-size `.sens` scans, extrapolated to
all of ScanNet (issue 28, item 6).

1. Writes `--scans` `.sens` scans of `--frames` frames at ScanNet's sizes (`write_sens`):
   1296 x 968 JPEG colour (quality 90, textured and noisy: ~200 KB a frame), 640 x 480
   uint16 depth in mm (smooth surfaces, noise, a few zero pixels), a camera trajectory with
   a few -inf poses, an IMU trailer.
2. Runs the paper profile's stages (`dvc repro -s <stage>`, synth to export-gaussians) in a
   work folder: the working tree committed into a fresh git repo (as tests/test_pipeline_e2e.py
   does), params = profiles/paper.yaml on those scans with the shipped tiny VLM
   models/tiny-llava-ov-2d (D = 64), C = 256, the demo's train-splat widths, 2 steps. Each
   stage's wall and CPU time (its processes' and DVC's), and the bytes and files it wrote.
3. Times separately: index-scans with nothing changed, train-splat's `open_scenes`,
   export-gaussians' reads of the context rows, `dvc status` of the DAG, and DVC's cost per
   tracked file (`dvc status` with and without a tracked folder of `--status-files` files).
4. Extrapolates to ScanNet (1,513 scans, 2,492,518 frames, 1,201 training scans) at the
   paper's widths (D = 3,584, C = 256) for `pool: 0` and `pool: 100`, beside the figures of
   issue 28 before this work and its targets.

    python benchmarks/scale.py                        # 4 x 600 frames, 5-13 min on 2 cores
    python benchmarks/scale.py --scans 3 --frames 104 --workers 1 --work /tmp/s --keep
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import yaml
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.artifacts.scan_manifest import build_manifest, read_manifest  # noqa: E402
from pipeline.artifacts.sens import write_sens  # noqa: E402
from pipeline.artifacts.tokens import compressors  # noqa: E402
from pipeline.artifacts.views import read_views  # noqa: E402
from pipeline.artifacts.zarr_groups import create_array  # noqa: E402
from pipeline.freesplat.data import open_scenes  # noqa: E402

MODEL = "models/tiny-llava-ov-2d"
STAGES = ("synth", "index-scans", "sample-frames", "extract-tokens",
          "train-ae", "encode-targets", "train-splat", "export-gaussians")  # fmt: skip
OUTPUTS = {  # stage -> what it writes under data/
    "index-scans": "scans.json",
    "sample-frames": "views",
    "extract-tokens": "tokens",
    "encode-targets": "targets",
    "export-gaussians": "gaussians",
}
COLOR, DEPTH = (1296, 968), (640, 480)  # ScanNet's colour and depth sizes (W, H)
K_COLOR = np.array([[1170.2, 0, 647.8, 0], [0, 1170.2, 483.8, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
K_DEPTH = np.array([[577.6, 0, 319.5, 0], [0, 577.9, 239.5, 0], [0, 0, 1, 0], [0, 0, 0, 1]])

# All of ScanNet v2 and the paper's widths.
SCANS, FRAMES, TRAIN_SCANS = 1513, 2_492_518, 1201
SENS_BYTES = 1.0e12  # the download's .sens files, about 1 TB
PAPER_D, GRID, TOKEN_SAMPLE, POOL_100 = 3584, 729, 44, 100
POOLS = {"pool 0": FRAMES, "pool 100": SCANS * POOL_100}  # frames in the stores

# Issue 28: the figures before this work, and its targets.
BEFORE = {
    "disk": "13.9 TB (~28 TB with DVC), 12.05 TB of it tokens; tokens 1.0 TB at pool 100",
    "files": "~60 M (24 a frame) + 7.5 M of the export layout",
    "open": "~100 min (3.04 ms a frame)",
    "status": "~16 min (0.126 ms a file); ~4 h the first time",
    "export": "SensReader export: 206 core-hours, 0.8-1.3 TB, 7.5 M files",
    "sample": "69 ms of CPU a frame (48 core-hours at pool 0)",
}
TARGET_TB, TARGET_FILES, TARGET_OPEN_S, TARGET_STATUS_S = 2.5, 20, 120.0, 120.0


# --- 1. the scans ---------------------------------------------------------------------------


def base_image(rng: np.random.Generator, margin: int) -> np.ndarray:
    """A textured colour image `margin` pixels larger than a frame each way: large and
    medium blobs and pixel noise (JPEG at quality 90: about 200 KB, like ScanNet's)."""
    w, h = COLOR[0] + margin, COLOR[1] + margin

    def blobs(cells: tuple[int, int], resample: Image.Resampling) -> np.ndarray:
        small = rng.integers(0, 256, (*cells, 3), dtype=np.uint8)
        return np.asarray(Image.fromarray(small).resize((w, h), resample), np.float32)

    image = 0.7 * blobs((12, 16), Image.Resampling.BICUBIC)
    image += 0.3 * blobs((120, 160), Image.Resampling.BILINEAR)
    image += rng.normal(0.0, 1.5, image.shape)
    return np.clip(image, 0, 255).astype(np.uint8)


def base_depth(rng: np.random.Generator, margin: int) -> np.ndarray:
    """Smooth surfaces in mm (a tilted plane with a wave, 1.5-5 m) `margin` pixels larger."""
    h, w = DEPTH[1] + margin, DEPTH[0] + margin
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    tilt = rng.uniform(0.5, 2.0, 2)
    return 1800 + tilt[0] * xx + tilt[1] * yy + 300 * np.sin(xx / 80 + rng.uniform(0, 6))


def trajectory(n: int, rng: np.random.Generator) -> np.ndarray:
    """Camera-to-world [n, 4, 4] (OpenCV axes) walking round a room and looking about, with
    tracking lost (-inf, as ScanNet writes it) on a few frames."""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    yaw = t + 0.3 * np.sin(3 * t)
    c2w = np.tile(np.eye(4), (n, 1, 1))
    forward = np.stack([np.cos(yaw), np.sin(yaw), np.full(n, -0.2)], 1)
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    right = np.stack([np.sin(yaw), -np.cos(yaw), np.zeros(n)], 1)
    down = np.cross(forward, right)
    c2w[:, :3, :3] = np.stack([right, down, forward], 2)
    c2w[:, :3, 3] = np.stack([2 + 1.5 * np.cos(t), 2 + 1.5 * np.sin(t), np.full(n, 1.4)], 1)
    lost = rng.choice(n, size=min(3, n // 50 + 1), replace=False)
    c2w[lost] = -np.inf
    return c2w


def write_scan(path: Path, frames: int, seed: int) -> None:
    """One `.sens` scan: each frame a window rolled over base images, with fresh depth
    noise and a few zero pixels."""
    rng = np.random.default_rng(seed)
    margin = 256
    bases = [base_image(rng, margin) for _ in range(3)]
    depth0 = base_depth(rng, margin // 2)
    jpegs, depths = [], []
    for i in range(frames):
        x, y = (i * 7) % margin, (i * 5) % margin
        window = bases[i % len(bases)][y : y + COLOR[1], x : x + COLOR[0]]
        buffer = io.BytesIO()
        Image.fromarray(window).save(buffer, "JPEG", quality=90)
        jpegs.append(buffer.getvalue())
        dx, dy = x // 2, y // 2
        depth = depth0[dy : dy + DEPTH[1], dx : dx + DEPTH[0]] + rng.normal(0, 0.5, DEPTH[::-1])
        depth = np.round(depth).astype(np.uint16)
        depth.ravel()[rng.integers(0, depth.size, depth.size // 200)] = 0  # no reading
        depths.append(depth)
    imu = rng.normal(size=(frames, 15))
    write_sens(path, jpegs, depths, trajectory(frames, rng), K_COLOR, K_DEPTH, COLOR, imu)


def write_user_data(user: Path, scans: int, frames: int, workers: int) -> list[str]:
    """user/scans/<scene>/<scene>.sens, user/splits (the last scan val, the others train)
    and user/qa (a placeholder: no stage run here reads the questions); the scene ids."""
    ids = [f"scene{i:04d}_00" for i in range(scans)]
    for scene in ids:
        (user / "scans" / scene).mkdir(parents=True)
    with ProcessPoolExecutor(workers) as pool:
        paths = [user / "scans" / s / f"{s}.sens" for s in ids]
        list(pool.map(write_scan, paths, [frames] * scans, range(scans)))
    (user / "splits").mkdir()
    (user / "splits" / "scannetv2_train.txt").write_text("\n".join(ids[:-1]) + "\n")
    (user / "splits" / "scannetv2_val.txt").write_text(ids[-1] + "\n")
    (user / "qa").mkdir()
    (user / "qa" / "README.txt").write_text("no questions: the benchmark stops at export\n")
    return ids


# --- 2. the work folder and the stages -------------------------------------------------------


def env() -> dict[str, str]:
    return {
        **os.environ,
        "DVC_NO_ANALYTICS": "1",
        "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}",
        "GIT_AUTHOR_NAME": "bench", "GIT_AUTHOR_EMAIL": "bench@localhost",
        "GIT_COMMITTER_NAME": "bench", "GIT_COMMITTER_EMAIL": "bench@localhost",
    }  # fmt: skip


def sh(args: list[str], cwd: Path) -> str:
    done = subprocess.run(args, cwd=cwd, env=env(), capture_output=True, text=True)
    if done.returncode != 0:
        sys.exit(f"{' '.join(args)} failed ({done.returncode}):\n"
                 f"{done.stdout[-3000:]}\n{done.stderr[-5000:]}")  # fmt: skip
    return done.stdout + done.stderr


def clone(work: Path) -> None:
    """The working tree (tracked and untracked-but-not-ignored files) committed in `work`."""
    files = sh(["git", "ls-files", "-co", "--exclude-standard", "-z"], ROOT).split("\0")
    for name in filter(None, files):
        if (ROOT / name).is_file():
            (work / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / name, work / name)
    sh(["git", "init", "-q"], work)
    (work / ".git" / "info" / "exclude").write_text("/user/\n/extra/\n")


def paper_params() -> dict:
    """profiles/paper.yaml on user/ with the tiny VLM, C = 256, the demo's splat widths."""
    params = yaml.safe_load((ROOT / "profiles" / "paper.yaml").read_text())
    demo = yaml.safe_load((ROOT / "profiles" / "demo.yaml").read_text())
    params |= {"scenes_root": "user/scans", "qa_root": "user/qa", "splits_root": "user/splits"}
    for section, key in (("extract_tokens", "model"), ("answer", "model"), ("score", "judge")):
        params[section][key] = MODEL
    for section in ("extract_tokens", "answer"):
        params[section]["dtype"] = "auto"
    params["score"]["judge_dtype"] = "auto"
    params["train_ae"] |= {"encoder_dims": [128, 256], "decoder_dims": [128], "epochs": 1}
    paper = params["train_splat"]
    splat = demo["train_splat"] | {k: paper[k] for k in ("view_sampler", "code_targets",
                                                          "cycle_momentum")}  # fmt: skip
    splat |= {"steps": 2, "checkpoint_every": 2, "pct_start": 0.5,
              "scene_list": "user/splits/scannetv2_train.txt"}  # fmt: skip
    splat["model"] = demo["train_splat"]["model"] | {
        k: paper["model"][k] for k in ("mode", "color_from_pixels")
    }
    params["train_splat"] = splat
    params["distributed"]["launcher"] = ""
    return params


def prepare(work: Path, args: argparse.Namespace) -> tuple[list[str], float]:
    """The work folder: the clone, the scans, params.yaml (with `sample_frames.workers`);
    the seconds writing the scans took."""
    clone(work)
    start = time.perf_counter()
    ids = write_user_data(work / "user", args.scans, args.frames, args.workers)
    seconds = time.perf_counter() - start
    params = paper_params()
    params["sample_frames"]["workers"] = args.workers
    (work / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    sh(["git", "add", "-A"], work)
    sh(["git", "commit", "-q", "-m", "scale benchmark"], work)
    return ids, seconds


def timed(args: list[str], cwd: Path) -> tuple[float, float]:
    """(wall s, CPU s of it and its children) of a command that must succeed."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    sh(args, cwd)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def size_of(path: Path) -> tuple[int, int]:
    """(bytes, files) of a file or of every file under a folder."""
    if path.is_file():
        return path.stat().st_size, 1
    sizes = [p.stat().st_size for p in path.rglob("*") if p.is_file()]
    return sum(sizes), len(sizes)


def pool_frames(store: Path) -> int:
    """Frames of a views store (its `frame_ids` array's length, from its metadata)."""
    return json.loads((store / "frame_ids" / "zarr.json").read_text())["shape"][0]


def files_per_scene(folder: Path, scene: str) -> int:
    """Files of one scene in a per-scene output folder (a store, or files named after it)."""
    return sum(size_of(p)[1] for p in folder.iterdir() if p.name.startswith(scene))


# --- 3. separate measurements ----------------------------------------------------------------


def median_seconds(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median (wall s, CPU s of this process, its threads included) of `repeats` calls."""
    walls, cpus = [], []
    for _ in range(repeats):
        start, cpu = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - start)
        cpus.append(time.process_time() - cpu)
    return statistics.median(walls), statistics.median(cpus)


def status_seconds(work: Path) -> tuple[float, float]:
    """(wall s, CPU s) of `dvc status` of the whole DAG, warm (the second of two runs)."""
    sh(["dvc", "status"], work)
    return timed(["dvc", "status"], work)


def status_per_file(work: Path, files: int) -> list[tuple[float, float]]:
    """(wall s, CPU s) of: `dvc status`, `dvc add` of a folder of `files` small files, and
    `dvc status` again: DVC's per-file status cost is the difference over `files`."""
    without = status_seconds(work)
    extra = work / "extra"
    for i in range(0, files, 1000):
        part = extra / f"{i // 1000:03d}"
        part.mkdir(parents=True)
        for j in range(i, min(i + 1000, files)):
            (part / f"{j}.bin").write_bytes(j.to_bytes(8, "little") * 8)
    add = timed(["dvc", "add", "-q", "extra"], work)
    return [without, add, status_seconds(work)]


def md5_speed(megabytes: int = 256) -> float:
    """Bytes a second MD5 hashes on one core (what DVC computes for an unhashed output)."""
    data = np.random.default_rng(0).bytes(megabytes * 2**20)
    start = time.perf_counter()
    hashlib.md5(data).digest()
    return len(data) / (time.perf_counter() - start)


def token_ratio(frames: int = 4) -> float:
    """Zstd(1)'s bytes over raw of a float16 proxy of D = 3,584 tokens, stored as
    extract-tokens stores them (a chunk a frame): normal values, log-normal channel scales."""
    import zarr

    rng = np.random.default_rng(0)
    scale = np.exp(rng.normal(0, 1, PAPER_D)).astype(np.float32)
    with tempfile.TemporaryDirectory() as tmp:
        group = zarr.open_group(Path(tmp) / "t.zarr", mode="w", zarr_format=3)
        shape = (frames, GRID, PAPER_D)
        array = create_array(group, "tokens", shape, "float16", (1, GRID, PAPER_D),
                             compressors("zstd", 1))  # fmt: skip
        for f in range(frames):
            array[f] = (rng.standard_normal((GRID, PAPER_D)) * scale).astype(np.float16)
        stored = size_of(Path(tmp) / "t.zarr" / "tokens" / "c")[0]
    return stored / (frames * GRID * PAPER_D * 2)


# --- 4. the tables ---------------------------------------------------------------------------


def tb(x: float) -> str:
    return f"{x / 1e12:.3f} TB"


def verdict(ok: bool) -> str:
    return "**pass**" if ok else "**fail**"


def run_table(rows: list[tuple], n_scans: int, frames: int, cache: tuple[int, int]) -> list[str]:
    lines = ["| stage | wall s | CPU s | output | MB | files | KB a frame | files a scan |",
             "|---|---:|---:|---|---:|---:|---:|---:|"]  # fmt: skip
    for stage, wall, cpu, out, size, files in rows:
        extra = (f"data/{out} | {size / 1e6:.1f} | {files} | {size / frames / 1e3:.1f} | "
                 f"{files / n_scans:.1f}" if out else " | | | |")  # fmt: skip
        lines.append(f"| {stage} | {wall:.1f} | {cpu:.1f} | {extra} |")
    lines.append(f"| DVC's cache | | | .dvc/cache | {cache[0] / 1e6:.1f} | {cache[1]} | | |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scans", type=int, default=4, help="scans (the last one is val)")
    parser.add_argument("--frames", type=int, default=600, help="frames a scan (>= 104)")
    parser.add_argument("--workers", type=int, default=2, help="sample-frames --workers")
    parser.add_argument("--work", type=Path, default=None, help="default: a temporary folder")
    parser.add_argument("--keep", action="store_true", help="keep the work folder")
    parser.add_argument("--status-files", type=int, default=20_000)
    parser.add_argument("--open-repeats", type=int, default=50)
    args = parser.parse_args()
    if args.scans < 3 or args.frames < 104:
        parser.error("needs 3 scans or more (train-ae holds one training scan out) and 104 "
                     "frames or more (100 context views of the usable frames)")  # fmt: skip
    work = args.work or Path(tempfile.mkdtemp(prefix="splattalk-scale-"))
    if work.exists() and any(work.iterdir()):
        parser.error(f"--work {work} is not empty")
    work.mkdir(parents=True, exist_ok=True)
    try:
        report(work, args)
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
        else:
            print(f"\n(work folder kept: {work})")


def report(work: Path, args: argparse.Namespace) -> None:
    """Steps 1-4 in `work`, printing the tables."""
    load = os.getloadavg()[0]  # the machine's other work inflates wall times, not CPU ones
    ids, write_s = prepare(work, args)
    sens = sum(size_of(work / "user" / "scans" / s / f"{s}.sens")[0] for s in ids)
    n, frames = len(ids), args.scans * args.frames
    print(f"wrote {n} .sens scans of {args.frames} frames in {write_s:.0f} s", flush=True)
    rows, cpu = [], {}
    for stage in STAGES:
        wall, cpu[stage] = timed(["dvc", "repro", "-s", stage], work)
        out = OUTPUTS.get(stage, "")
        size, files = size_of(work / "data" / out) if out else (0, 0)
        rows.append((stage, wall, cpu[stage], out, size, files))
        print(f"{stage}: {wall:.1f} s", flush=True)
    cache = size_of(work / ".dvc" / "cache")
    data = work / "data"
    usable = sum(pool_frames(data / "views" / f"{s}.zarr") for s in ids)
    # 3. separately: (what, wall s, CPU s, per); the extrapolation reads the wall times
    manifest = data / "scans.json"
    before = manifest.stat().st_ino, manifest.read_bytes()
    rerun = timed(["dvc", "repro", "-s", "index-scans"], work)
    same = manifest.read_bytes() == before[1]
    relinked = manifest.stat().st_ino != before[0]
    previous = read_manifest(manifest)
    folders = [work / "user" / "scans" / s for s in ids]
    reindex = median_seconds(lambda: build_manifest("user/scans", folders, previous), 20)
    index = median_seconds(lambda: build_manifest("user/scans", folders), 3)  # headers read
    train = ids[:-1]
    opening = median_seconds(
        lambda: open_scenes(data / "views", data / "targets", only=train), args.open_repeats
    )
    exports = median_seconds(
        lambda: [read_views(data / "views" / f"{s}.zarr", context_only=True) for s in ids], 5
    )
    dag_files = sum(size_of(data / out)[1] for out in OUTPUTS.values())
    status, add, with_extra = status_per_file(work, args.status_files)
    extra = f"{args.status_files:,}"
    separate = [
        (f"index-scans rerun, nothing changed (`dvc repro -s`): scans.json "
         f"{'the same bytes' if same else '**changed**'}"
         f"{', relinked by DVC (new inode)' if relinked else ''}", *rerun, 1),
        ("build_manifest with nothing changed, in-process, a scan", *reindex, n),
        ("build_manifest from nothing (every header read), in-process, a frame", *index,
         frames),
        (f"open_scenes (train-splat's opening), median of {args.open_repeats}, a scan",
         *opening, len(train)),
        ("read_views(context_only) (export's reads), a scan", *exports, n),
        (f"dvc status, whole DAG ({dag_files} output files)", *status, 1),
        (f"dvc add of {extra} small files, a file (hashed the first time)", *add,
         args.status_files),
        (f"dvc status with those {extra} files tracked too", *with_extra, 1),
    ]  # fmt: skip
    print_tables(dict(
        args=args, ids=ids, n=n, frames=frames, usable=usable, rows=rows, cpu=cpu, data=data,
        cache=cache, sens=sens, write_s=write_s, separate=separate, dag_files=dag_files,
        load=(load, os.getloadavg()[0]),
        rerun=rerun[0], reindex=reindex[0] / n, open_s=opening[0] / len(train),
        export_s=exports[0] / n, status=status[0],
        per_file=max(with_extra[0] - status[0], 0.0) / args.status_files,
        index_frame=index[1] / frames, ratio=token_ratio(), md5=md5_speed(),
    ))  # fmt: skip


def print_tables(m: dict) -> None:
    """The four tables of the docstring, from `report`'s measurements `m`."""
    args, n, frames, usable, rows = m["args"], m["n"], m["frames"], m["usable"], m["rows"]
    sizes = {out: size for _, _, _, out, size, _ in rows if out}
    print(f"\n## Run: {n} scans x {args.frames} frames ({usable} usable), paper profile, "
          f"tiny VLM (D = 64), C = 256, sample-frames --workers {args.workers}; "
          f"{os.cpu_count()} CPUs, load average {m['load'][0]:.1f} before, "
          f"{m['load'][1]:.1f} after\n")
    print("\n".join(run_table(rows, n, usable, m["cache"])))
    sens_frame = m["sens"] / frames
    print(f"\n.sens: {sens_frame / 1e3:.0f} KB a frame (real ScanNet: "
          f"{SENS_BYTES / FRAMES / 1e3:.0f} KB, ~1 TB / {FRAMES:,} frames); written in "
          f"{m['write_s']:.0f} s.\n")
    print("| measured separately | wall s | CPU s |\n|---|---:|---:|")
    for what, wall, cpu, per in m["separate"]:
        unit = (1, "") if wall / per >= 0.1 else (1e3, " ms")
        print(f"| {what} | {wall / per * unit[0]:.4g}{unit[1]} | "
              f"{cpu / per * unit[0]:.4g}{unit[1]} |")  # fmt: skip
    print(f"| DVC's status cost a tracked file (the difference) | "
          f"{m['per_file'] * 1e3:.4f} ms | |")
    print(f"| MD5 on one core (DVC's hash) | {m['md5'] / 1e6:.0f} MB/s | |")
    print(f"| Zstd(1) / raw, float16 proxy of D = 3,584 tokens | {m['ratio']:.3f} | |")
    print(f"| Zstd(1) / raw, this run's D = 64 tokens store | "
          f"{sizes['tokens'] / (n * TOKEN_SAMPLE * GRID * 64 * 2):.3f} | |")
    print("\n".join(extrapolation(m, sizes)))


def extrapolation(m: dict, sizes: dict[str, int]) -> list[str]:
    """Table 4: all of ScanNet at the paper's widths, pool 0 and pool 100."""
    n, usable, cpu, data = m["n"], m["usable"], m["cpu"], m["data"]
    token_bytes = SCANS * TOKEN_SAMPLE * GRID * PAPER_D * 2 * m["ratio"]
    store_files = {out: files_per_scene(data / out, m["ids"][0])
                   for out in ("views", "tokens", "targets", "gaussians")}  # fmt: skip
    sample_frames_here = m["args"].scans * TOKEN_SAMPLE
    lines = [f"\n## All of ScanNet ({SCANS:,} scans, {FRAMES:,} frames, {TRAIN_SCANS:,} "
             f"training scans), D = {PAPER_D:,}, C = 256\n",
             "| figure | pool 0 | pool 100 | before (issue 28) | target |",
             "|---|---:|---:|---|---|"]  # fmt: skip
    disk, disk_dvc = {}, {}
    for pool, pool_frames in POOLS.items():
        per = {
            "scans.json": sizes["scans.json"] / n * SCANS,
            "views": sizes["views"] / usable * pool_frames,
            "tokens": token_bytes,
            "targets": sizes["targets"] / usable * pool_frames,
            "gaussians": sizes["gaussians"] / n * SCANS,
        }
        disk[pool] = per
        disk_dvc[pool] = 2 * sum(per.values()) - per["targets"]  # targets: cache: false
    for out in ("views", "tokens", "targets", "gaussians"):
        note = {"tokens": f"{TOKEN_SAMPLE} frames a scan, {GRID} x {PAPER_D:,} x 2 B x "
                          f"{m['ratio']:.3f} (Zstd(1) on a float16 proxy)",
                "targets": "codes measured at C = 256; not in DVC's cache",
                "gaussians": "measured at C = 256, 100 context views"}.get(out, "")  # fmt: skip
        before = "12.05 TB (1.0 TB at pool 100)" if out == "tokens" else ""
        lines.append(f"| disk: data/{out} | {tb(disk['pool 0'][out])} | "
                     f"{tb(disk['pool 100'][out])} | {before} | {note} |")
    total = {pool: sum(per.values()) for pool, per in disk.items()}
    ok = disk_dvc["pool 0"] <= TARGET_TB * 1e12
    lines += [
        f"| disk: outputs | {tb(total['pool 0'])} | {tb(total['pool 100'])} | 13.9 TB | |",
        f"| disk: outputs + DVC's cache | {tb(disk_dvc['pool 0'])} | "
        f"{tb(disk_dvc['pool 100'])} | ~28 TB | <= {TARGET_TB} TB at pool 0: {verdict(ok)} |",
        f"| disk: input .sens (read in place) | {tb(SENS_BYTES)} | {tb(SENS_BYTES)} | "
        f"+ 0.8-1.3 TB export layout | `.sens` read, no export: {verdict(True)} |",
    ]
    most = max(store_files.values())
    files = sum(store_files.values()) * SCANS + 1
    per_store = ", ".join(f"{k} {v}" for k, v in store_files.items())
    lines += [
        f"| files a scene ({per_store}) | {most} max | {most} max | 24 a frame | "
        f"<= {TARGET_FILES} a store: {verdict(most <= TARGET_FILES)} |",
        f"| files in all | {files / 1e3:.1f} k | {files / 1e3:.1f} k | {BEFORE['files']} | |",
    ]
    hours = {
        "index-scans, first time": (m["index_frame"], {p: FRAMES for p in POOLS}),
        "sample-frames": (cpu["sample-frames"] / usable, POOLS),
        "extract-tokens, CPU share": (cpu["extract-tokens"] / sample_frames_here,
                                      {p: SCANS * TOKEN_SAMPLE for p in POOLS}),
        "encode-targets, CPU share": (cpu["encode-targets"] / usable, POOLS),
    }  # fmt: skip
    for name, (per_frame, counts) in hours.items():
        before = BEFORE["sample"] if name == "sample-frames" else ""
        lines.append(f"| core-hours: {name} ({per_frame * 1e3:.3g} ms a frame) | "
                     f"{per_frame * counts['pool 0'] / 3600:.1f} | "
                     f"{per_frame * counts['pool 100'] / 3600:.1f} | {before} | |")
    lines.append(f"| core-hours: export layout | 0 | 0 | {BEFORE['export']} | |")
    open_all = m["open_s"] * TRAIN_SCANS
    add_file = next(wall / per for what, wall, _, per in m["separate"] if "dvc add" in what)
    first = {pool: files * add_file + total[pool] / m["md5"] for pool in POOLS}
    rerun = m["rerun"] + m["reindex"] * (SCANS - n)
    status = m["status"] + m["per_file"] * max(files - m["dag_files"], 0)
    lines += [
        f"| index-scans rerun, nothing changed ({m['reindex'] * 1e3:.2f} ms a scan + DVC's "
        f"{m['rerun']:.1f} s here) | {rerun:.1f} s | {rerun:.1f} s | | |",
        f"| opening the {TRAIN_SCANS:,} training scans | {open_all:.1f} s | {open_all:.1f} s | "
        f"{BEFORE['open']} | <= 2 min: {verdict(open_all <= TARGET_OPEN_S)} |",
        f"| export's reads, {SCANS:,} scans | {m['export_s'] * SCANS:.1f} s | "
        f"{m['export_s'] * SCANS:.1f} s | | |",
        f"| dvc status (DAG here + {m['per_file'] * 1e3:.4f} ms a file) | {status:.1f} s | "
        f"{status:.1f} s | {BEFORE['status']} | <= 2 min: {verdict(status <= TARGET_STATUS_S)} |",
        f"| first dvc status after a clone (files at dvc add's cost, bytes at "
        f"{m['md5'] / 1e6:.0f} MB/s), core-hours | {first['pool 0'] / 3600:.2f} | "
        f"{first['pool 100'] / 3600:.2f} | ~4 h | |",
        "",
        "CPU seconds of a stage are its processes' and DVC's together (model loading "
        "included); index-scans' first time is build_manifest in-process. Not measured here: "
        "the 7B VLM's vision tower and projector on a GPU (extract-tokens, encode-targets: "
        "their CPU share above is decoding and resizing the frames, with the tiny VLM), "
        "train-ae, train-splat and export-gaussians at the paper's widths (run here with tiny "
        "widths and 2 steps), and reading from a disk: every file here is in the page cache "
        "(the first `dvc status` after a clone reads every output once). Files a scene do not "
        "grow with frames (at most 16 shards an array), so they scale by scans; bytes by frames.",
    ]
    return lines


if __name__ == "__main__":
    main()
