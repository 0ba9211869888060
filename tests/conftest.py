"""Session hooks for the whole suite: the longest test files are scheduled first."""

from __future__ import annotations

from pathlib import Path

import pytest

# Files that take minutes each (`pytest --durations=0`), longest first. `make test` runs
# `-n 2 --dist loadfile --no-loadscope-reorder`: each worker takes the next file when it runs
# low, so the long files start at once and the many short ones fill in beside them. (xdist's
# default order, files with the most tests first, started the one-test files of several
# minutes last, with one worker idle.)
LONGEST_FIRST = (
    "tests/test_pipeline_e2e.py",
    "tests/qa/test_finetune.py",
    "tests/test_released_e2e.py",
    "tests/test_gpu_paper_script.py",
    "tests/test_real_layout_e2e.py",
    "tests/test_splatcore/test_triton_backend.py",
    "tests/test_splatcore/test_gpu_check.py",
    "tests/freesplat/test_training.py",
    "tests/vlm/test_learning_signal.py",
    "tests/freesplat/test_depth_loss.py",
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    missing = [p for p in LONGEST_FIRST if not (config.rootpath / p).is_file()]
    if missing:
        raise pytest.UsageError(f"tests/conftest.py: LONGEST_FIRST names missing {missing}")
    rank = {path: i for i, path in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(Path(item.nodeid.split("::")[0]).as_posix(),
                                         len(rank)))  # fmt: skip
