"""`distributed.timeout_s` reaches the process group: a rank that never comes to a barrier
makes the others fail after that long, naming it, instead of hanging."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest

from pipeline.core.distributed import DEFAULT_TIMEOUT_S, DistributedParams

# Rank 1 sleeps `late` seconds before the barrier (or, with late < 0, never comes to it).
WORKER = """
import sys, time
from pipeline.core.distributed import barrier, process_group
timeout, late = float(sys.argv[1]), float(sys.argv[2])
with process_group("cpu", timeout) as (rank, _, _):
    if rank == 1:
        time.sleep(abs(late))
    if rank == 0 or late >= 0:
        barrier()
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def two_ranks(timeout_s: float, late: float) -> tuple[subprocess.CompletedProcess, float]:
    """Run WORKER as ranks 0 and 1 of a gloo group; rank 0's result and its seconds."""
    port, start = str(free_port()), time.monotonic()
    procs = []
    for rank in (1, 0):
        env = {**os.environ, "RANK": str(rank), "LOCAL_RANK": str(rank), "WORLD_SIZE": "2",
               "MASTER_ADDR": "127.0.0.1", "MASTER_PORT": port, "OMP_NUM_THREADS": "1"}  # fmt: skip
        command = [sys.executable, "-c", WORKER, str(timeout_s), str(late)]
        procs.append(subprocess.Popen(command, env=env, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True))  # fmt: skip
    late_rank, first = procs
    out, err = first.communicate(timeout=120)
    seconds = time.monotonic() - start
    late_rank.communicate(timeout=120)
    return subprocess.CompletedProcess(first.args, first.returncode, out, err), seconds


def test_the_default_outlasts_nccls_ten_minutes():
    assert DistributedParams().timeout_s == DEFAULT_TIMEOUT_S > 600


@pytest.mark.slow
def test_a_rank_missing_the_barrier_times_out_after_timeout_s():
    result, seconds = two_ranks(timeout_s=3, late=-6)
    assert result.returncode != 0
    assert "Timed out waiting 3000ms" in result.stderr
    assert seconds < 60  # started, waited 3 s and failed; not the default's two hours


@pytest.mark.slow
def test_a_late_rank_within_timeout_s_is_waited_for():
    result, _ = two_ranks(timeout_s=60, late=6)
    assert result.returncode == 0, result.stderr[-2000:]
