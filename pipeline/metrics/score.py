"""`splattalk score`: metrics of a predictions JSONL against a benchmark's annotation file.

`score(...)` returns the docs/design.md metric keys (values x100, plus `n`) with the protocol and
bookkeeping; the CLI and the `evaluate` stage both call it, `run` also writes the JSON file.

Protocols for ScanQA / SQA3D (docs/scoring.md): `leo` (LEO's cleaning and sequential
matcher, n-gram scores without a tokenizer), `chatscene` (period strip + LEO's cleaning,
"prediction in answers" EM, PTB-tokenized n-grams) and `scanqa` (the ScanQA script: raw-string
EM@1, PTB-tokenized n-grams). MSQA is scored by LLM-Match with a judge model.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.ownership import json_with
from pipeline.core.params import param
from pipeline.metrics import captions, llm_match
from pipeline.metrics.cleaning import CLEANERS
from pipeline.metrics.matching import MATCHERS
from pipeline.metrics.readers import READERS, Predictions, Reference, read_predictions
from pipeline.vlm.checkpoints import DTYPES

DATASETS = tuple(READERS)
PROTOCOLS = tuple(CLEANERS)
PTB_PROTOCOLS = {"chatscene", "scanqa"}  # LEO scores the cleaned strings untokenized
# Every metric sees at most this many characters of a prediction (`capped_predictions` counts
# the longer ones): METEOR's time grows with the length and a 10 MB line never returned, and a
# benchmark answer is a few words, so a longer prediction cannot match any better.
MAX_PREDICTION_CHARS = 1000


@dataclasses.dataclass
class ScoreParams:
    """The `score` section of params.yaml (the judge is used for MSQA only)."""

    protocol: str = param("leo", choices=PROTOCOLS)  # leo | chatscene | scanqa
    prediction_field: str = "prediction"
    judge: str = "data/models/tiny-llava-ov"  # paper: a strong instruction-tuned LLM
    judge_revision: str | None = None  # pin a commit sha when judge is a hub id
    judge_dtype: str = param("auto", choices=DTYPES)  # bf16 on CUDA, float32 on CPU
    judge_max_new_tokens: int = param(16, ge=1)
    # evaluate: scoring a scene the 3D model or the LoRA was trained on is an error unless true
    allow_trained_scenes: bool = False


def _join(
    predictions: Predictions, refs: dict[str, Reference], annotations: Path
) -> list[tuple[str, Reference]]:
    """(prediction, reference) in prediction-file order; an unknown question_id is an error."""
    pairs = []
    for qid, prediction in predictions.by_id.items():
        if qid not in refs:
            raise InputError(
                f"{predictions.path}:{predictions.line_of[qid]}",
                f"question_id {qid} is not in {annotations}",
            )
        pairs.append((prediction, refs[qid]))
    return pairs


def exact_match(
    predictions: Sequence[str], answers: Sequence[Sequence[str]], protocol: str
) -> dict[str, float | None]:
    """EM@1 and EM@1-R (x100; EM@1-R None under `scanqa`) with the protocol's cleaning."""
    clean, match = CLEANERS[protocol], MATCHERS[protocol]
    flags = [
        match(clean(p), [clean(a) for a in refs])
        for p, refs in zip(predictions, answers, strict=True)
    ]
    em = 100.0 * sum(e for e, _ in flags) / len(flags)
    refined = None if flags[0][1] is None else 100.0 * sum(bool(r) for _, r in flags) / len(flags)
    return {"EM@1": em, "EM@1-R": refined}


def caption_metrics(
    predictions: Sequence[str], answers: Sequence[Sequence[str]], protocol: str
) -> dict[str, Any]:
    """BLEU-1..4, METEOR, ROUGE_L, CIDEr (x100) and SPICE (or why not) under the protocol."""
    captions.meteor()  # start METEOR's slow JVM now; it loads while the rest is computed
    clean = CLEANERS[protocol]
    hyps = [clean(p) for p in predictions]
    refs = [[clean(a) for a in answers_] for answers_ in answers]
    if protocol in PTB_PROTOCOLS:
        hyps, refs = captions.ptb_tokenize(hyps, refs)
    spice, status = captions.spice_score(hyps, refs)
    return {**captions.ngram_scores(hyps, refs), "SPICE": spice, "SPICE_status": status}


def score(
    dataset: str,
    predictions: Path,
    annotations: Path,
    protocol: str = "leo",
    *,
    prediction_field: str = "prediction",
    skip_bad_lines: bool = False,
    judge: llm_match.Judge | None = None,
    judge_name: str = "",
) -> dict[str, Any]:
    """The metrics of `predictions` (JSONL) joined on question_id with `annotations`.

    ScanQA: EM@1, EM@1-R, BLEU-1..4, METEOR, ROUGE_L, CIDEr, SPICE; SQA3D: EM@1, EM@1-R;
    MSQA: LLM-Match per merged column and Overall (needs `judge`, named `judge_name`), and
    EM@1 / EM@1-R against the first answer.
    Values x100; `n` = questions scored. CIDEr depends on the scored set: score a split at once.
    Predictions are cut to MAX_PREDICTION_CHARS first (`capped_predictions` counts them).
    """
    if dataset not in READERS:
        raise InputError(dataset, f"unknown dataset; choose one of {', '.join(DATASETS)}")
    if protocol not in CLEANERS:
        raise InputError(protocol, f"unknown protocol; choose one of {', '.join(PROTOCOLS)}")
    refs = READERS[dataset](Path(annotations))
    preds = read_predictions(Path(predictions), prediction_field, skip_bad_lines)
    pairs = _join(preds, refs, Path(annotations))
    texts = [p[:MAX_PREDICTION_CHARS] for p, _ in pairs]
    answers = [r.answers for _, r in pairs]
    metrics: dict[str, Any] = {"dataset": dataset}
    # Empty after cleaning: LEO's refined match counts such a prediction as correct.
    clean = CLEANERS["scanqa" if dataset == "msqa" else protocol]
    if dataset == "msqa":
        if judge is None:
            raise ValueError("MSQA is scored by LLM-Match: pass a judge")
        # MSR3D grades against the first ground-truth answer.
        items = [
            llm_match.Item(r.question, p, r.answers[0], r.type)
            for p, (_, r) in zip(texts, pairs, strict=True)
        ]
        metrics |= {
            "protocol": "llm-match",
            "em_protocol": protocol,
            "judge": judge_name,
            "judge_prompt_sha256": llm_match.prompt_sha256(),
        }
        metrics |= llm_match.llm_match(items, judge)
        # MSR3D's evaluator also reports exact match against that first answer (paper Table 4).
        metrics |= exact_match(texts, [r.answers[:1] for _, r in pairs], protocol)
    else:
        metrics |= {"protocol": protocol, **exact_match(texts, answers, protocol)}
        if dataset == "scanqa":
            metrics |= caption_metrics(texts, answers, protocol)
    return metrics | {
        "n": len(pairs),
        "unanswered": len(refs) - len(pairs),
        "empty_predictions": sum(not clean(p).strip() for p in texts),
        "capped_predictions": sum(len(p) > MAX_PREDICTION_CHARS for p, _ in pairs),
        "bad_lines": len(preds.bad_lines),
        "bad_line_numbers": preds.bad_lines,
    }


SCORES_FILE = json_with("a scores file", "dataset", "n", "unanswered")


def write_metrics(metrics: dict[str, Any], out: Path) -> None:
    """The metrics as indented JSON, written atomically."""
    with atomic_path(out, SCORES_FILE) as tmp:
        tmp.write_text(json.dumps(metrics, indent=2) + "\n")


def summary(metrics: dict[str, Any]) -> str:
    """The headline numbers for the stage's closing line."""
    if metrics["dataset"] == "msqa":
        overall = metrics["LLM-Match"]["Overall"]
        shown = "n/a" if overall is None else f"{overall:.2f}"
        parts = [f"LLM-Match {shown}", f"{metrics['parse_failures']} unparsed marks (left out)"]
    else:
        parts = [
            f"{key} {metrics[key]:.2f}"
            for key in ("EM@1", "EM@1-R", "CIDEr")
            if metrics.get(key) is not None
        ]
    parts.append(f"protocol {metrics['protocol']}")
    if metrics["bad_lines"]:
        lines = ", ".join(map(str, metrics["bad_line_numbers"][:10]))
        plural = "s" if metrics["bad_lines"] > 1 else ""
        parts.append(f"{metrics['bad_lines']} bad line{plural} skipped ({lines})")
    return "; ".join(parts)


def lazy_judge(params: ScoreParams, device: str) -> llm_match.Judge:
    """The params' judge, loaded at its first call (after the inputs have been checked)."""

    @functools.cache
    def loaded() -> llm_match.Judge:
        from pipeline.metrics.judge import load_judge

        return load_judge(
            params.judge,
            params.judge_revision,
            device,
            params.judge_dtype,
            params.judge_max_new_tokens,
        )

    return lambda prompt: loaded()(prompt)
