"""`splattalk` commands as `dvc repro` runs them: alone, or under the launcher of the paper
profiles (`torchrun --standalone --nproc-per-node N --no-python`), gloo on CPU."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml
from cli_harness import digest

BIN = Path(sys.executable).parent  # the venv's splattalk and torchrun
ROOT = Path(__file__).resolve().parents[1]


def launcher(ranks: int) -> list[str]:
    """The paper profiles' `distributed.launcher` for `ranks` processes; none for one."""
    if ranks == 1:
        return []
    return [str(BIN / "torchrun"), "--standalone", "--nproc-per-node", str(ranks), "--no-python"]


def splattalk(args: list[str], ranks: int = 1) -> subprocess.CompletedProcess:
    """Run `splattalk ARGS` on `ranks` processes; it must succeed. One intra-op thread in
    both cases (torchrun's default for several ranks), so CPU floats compare bit for bit."""
    env = {**os.environ, "OMP_NUM_THREADS": "1", "DVC_NO_ANALYTICS": "1"}
    command = [*launcher(ranks), str(BIN / "splattalk"), *args]
    result = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600)
    assert result.returncode == 0, result.stdout[-2000:] + result.stderr[-4000:]
    return result


def params_file(path: Path, **sections: dict[str, Any]) -> Path:
    """params.yaml (the demo profile) with the keys of `sections` replaced, written to `path`."""
    data = yaml.safe_load((ROOT / "params.yaml").read_text())
    for section, values in sections.items():
        data[section] = {**data[section], **values}
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def alone_and_on_two_ranks(before: Path, run: Callable[[Path, int], str]) -> tuple[Path, str]:
    """`run(out, ranks)` (a command writing into `out`, returning its log) alone and on two
    ranks, each into its own copy of the folder `before`; checks that both leave the same
    bytes, and returns the two-rank output and log."""
    for ranks in (1, 2):
        out = before.with_name(f"{before.name}-{ranks}")
        shutil.copytree(before, out)
        log = run(out, ranks)
    assert digest(before.with_name(f"{before.name}-1")) == digest(out)
    return out, log
