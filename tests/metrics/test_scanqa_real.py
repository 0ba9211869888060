"""The real LLaVA-3D-7B predictions against the real ScanQA val answers, under each protocol,
checked against pycocoevalcap's scorers called directly here.

METEOR's JVM is slow to start: everything here shares the one process of `captions.meteor()`.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path

import pytest
from pycocoevalcap.bleu.bleu import Bleu
from pycocoevalcap.cider.cider import Cider
from pycocoevalcap.rouge.rouge import Rouge
from pycocoevalcap.tokenizer.ptbtokenizer import PTBTokenizer

from pipeline.metrics import captions
from pipeline.metrics.cleaning import clean_answer, clean_chatscene
from pipeline.metrics.readers import read_predictions, scanqa_references
from pipeline.metrics.score import score

PREDICTIONS = "llava3d_7b_scanqa_val_predictions.jsonl"


@pytest.fixture(scope="module")
def joined(fixtures: Path) -> tuple[list[str], list[tuple[str, ...]]]:
    """(predictions, answers) of the 1,864 usable lines, in file order."""
    captions.meteor()  # start the JVM while the files are read
    preds = read_predictions(fixtures / PREDICTIONS, "text", skip_bad_lines=True)
    refs = scanqa_references(fixtures / "scanqa_v1.0_val.json")
    return list(preds.by_id.values()), [refs[qid].answers for qid in preds.by_id]


def direct(predictions: list[str], answers: list[tuple[str, ...]], ptb: bool) -> dict[str, float]:
    """pycocoevalcap as a user calls it (ScanQA's score.py when `ptb`), x100."""
    gts = {i: list(a) for i, a in enumerate(answers)}
    res = {i: [p] for i, p in enumerate(predictions)}
    if ptb:
        gts = PTBTokenizer().tokenize({i: [{"caption": a} for a in v] for i, v in gts.items()})
        res = PTBTokenizer().tokenize({i: [{"caption": v[0]}] for i, v in res.items()})
    with contextlib.redirect_stdout(io.StringIO()):
        bleu, _ = Bleu(4).compute_score(gts, res)
    values = [
        *bleu,
        captions.meteor().compute_score(gts, res)[0],
        Rouge().compute_score(gts, res)[0],
        Cider().compute_score(gts, res)[0],
    ]
    return {k: 100 * v for k, v in zip(captions.NGRAM_KEYS, values, strict=True)}


def run_score(fixtures: Path, protocol: str) -> dict:
    return score(
        "scanqa",
        fixtures / PREDICTIONS,
        fixtures / "scanqa_v1.0_val.json",
        protocol,
        prediction_field="text",
        skip_bad_lines=True,
    )


@pytest.mark.parametrize(
    ("protocol", "clean", "ptb", "em_hits", "em_r_hits"),
    [
        ("leo", clean_answer, False, 423, 842),
        ("chatscene", clean_chatscene, True, 507, 842),
        ("scanqa", str, True, 0, None),  # "Brown." is never a raw ScanQA answer
    ],
)
def test_real_predictions_match_pycocoevalcap(
    fixtures: Path, joined, protocol, clean, ptb, em_hits, em_r_hits
):
    predictions, answers = joined
    metrics = run_score(fixtures, protocol)
    expected = direct([clean(p) for p in predictions], [tuple(map(clean, a)) for a in answers], ptb)
    for key, value in expected.items():
        assert metrics[key] == pytest.approx(value, rel=1e-9, abs=1e-9), key
    assert metrics["n"] == 1864 and metrics["unanswered"] == 4675 - 1864
    assert metrics["bad_lines"] == 1 and metrics["bad_line_numbers"] == [149]
    assert metrics["protocol"] == protocol
    assert metrics["EM@1"] == pytest.approx(100 * em_hits / 1864)
    refined = metrics["EM@1-R"]
    assert (
        refined is None if em_r_hits is None else refined == pytest.approx(100 * em_r_hits / 1864)
    )
    if metrics["SPICE"] is None:
        assert metrics["SPICE_status"].startswith("unavailable: ")
    else:
        assert metrics["SPICE_status"] == "ok"
