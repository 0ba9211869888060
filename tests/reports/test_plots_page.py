"""`dvc plots show` draws offline: the tracked template inlines Vega and DVC uses it."""

from __future__ import annotations

import configparser
import os
import re
import runpy
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
TEMPLATE = ROOT / ".dvc" / "plots_template.html"
CHROMIUM = shutil.which("chromium")
EXTERNAL_SCRIPT = re.compile(r"<script[^>]*\bsrc\s*=\s*[\"']?(https?:)?//", re.IGNORECASE)


def test_the_tracked_template_is_the_generators_output():
    """A stale template (after a vl-convert-python upgrade) would hide the change."""
    generator = runpy.run_path(str(ROOT / "benchmarks" / "plots_template.py"))
    assert TEMPLATE.read_text(encoding="utf-8") == generator["template"]()


def test_dvc_config_names_the_template_and_it_loads_nothing_from_the_network():
    config = configparser.ConfigParser()
    config.read(ROOT / ".dvc" / "config")
    assert (ROOT / ".dvc" / config["plots"]["html_template"]) == TEMPLATE
    text = TEMPLATE.read_text(encoding="utf-8")
    assert "{plot_divs}" in text and "{scripts}" not in text  # no CDN tags from DVC
    assert not EXTERNAL_SCRIPT.search(text)
    assert "window.vegaEmbed=" in text.replace(" ", "")


def _plots_project(root: Path) -> Path:
    """A tiny git + DVC project with one line plot and the tracked template configured."""
    env = {**os.environ, "DVC_NO_ANALYTICS": "1"}
    bin_dir = Path(sys.executable).parent
    subprocess.run(["git", "init", "-q"], cwd=root, check=True)
    subprocess.run([bin_dir / "dvc", "init", "-q"], cwd=root, check=True, env=env)
    shutil.copy(TEMPLATE, root / ".dvc")
    shutil.copy(ROOT / ".dvc" / "config", root / ".dvc" / "config")
    (root / "loss.tsv").write_text("step\tloss\n0\t1.0\n1\t0.5\n2\t0.3\n")
    (root / "dvc.yaml").write_text("plots:\n  - loss.tsv:\n      x: step\n      y: loss\n")
    subprocess.run([bin_dir / "dvc", "plots", "show"], cwd=root, check=True, env=env,
                   capture_output=True)  # fmt: skip
    return root / "dvc_plots" / "index.html"


@pytest.mark.slow
def test_dvc_plots_show_writes_a_page_that_draws_without_a_network(tmp_path: Path):
    page = _plots_project(tmp_path)
    html = page.read_text(encoding="utf-8")
    assert not EXTERNAL_SCRIPT.search(html) and "vegaEmbed(" in html
    if CHROMIUM is None:
        pytest.skip("no chromium to draw the page with (the page itself was checked)")
    dom = subprocess.run(
        [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=5000",
         "--dump-dom", page.as_uri()],
        capture_output=True, text=True, timeout=120, check=True,
    ).stdout  # fmt: skip
    assert re.search(r'<svg[^>]*class="marks"|<canvas[^>]*class="marks"', dom), dom[:2000]
