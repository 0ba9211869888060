"""Captioning metrics from pycocoevalcap: BLEU-1..4, METEOR, ROUGE_L, CIDEr (+ SPICE if it can).

Scores are corpus-level over the items given in one call (CIDEr's document frequencies come
from their reference sets), so score a whole split at once. Values are x100.
"""

from __future__ import annotations

import contextlib
import functools
import io
import shutil
import subprocess
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.core.errors import InputError

if TYPE_CHECKING:
    from pycocoevalcap.meteor.meteor import Meteor

NGRAM_KEYS = ("BLEU-1", "BLEU-2", "BLEU-3", "BLEU-4", "METEOR", "ROUGE_L", "CIDEr")
# What pycocoevalcap's `get_stanford_models` would download on SPICE's first use.
SPICE_JARS = ("stanford-corenlp-3.6.0.jar", "stanford-corenlp-3.6.0-models.jar")

Corpus = dict[int, list[str]]


def require_java() -> None:
    """METEOR, the PTB tokenizer and SPICE are Java programs."""
    if shutil.which("java") is None:
        raise InputError("java", "no Java runtime on PATH (pycocoevalcap's METEOR and PTB use it)")


@functools.cache
def meteor() -> Meteor:
    """One METEOR 1.5 process per Python process: its start-up (paraphrase table) is slow.

    The JVM starts loading at once, so calling this early overlaps the load with other work.
    """
    from pycocoevalcap.meteor.meteor import Meteor

    require_java()
    return Meteor()


def ptb_tokenize(
    predictions: Sequence[str], references: Sequence[Sequence[str]]
) -> tuple[list[str], list[list[str]]]:
    """pycocoevalcap's PTBTokenizer (lower-cases, drops punctuation tokens) in one Java call."""
    from pycocoevalcap.tokenizer.ptbtokenizer import PTBTokenizer

    require_java()
    captions = {("pred", i): [{"caption": p}] for i, p in enumerate(predictions)}
    captions |= {("ref", i): [{"caption": r} for r in refs] for i, refs in enumerate(references)}
    tokens = PTBTokenizer().tokenize(captions)
    n = len(predictions)
    return [tokens[("pred", i)][0] for i in range(n)], [tokens[("ref", i)] for i in range(n)]


def _corpora(
    predictions: Sequence[str], references: Sequence[Sequence[str]]
) -> tuple[Corpus, Corpus]:
    """pycocoevalcap's input dicts, keyed by item index: (references, one hypothesis each)."""
    if len(predictions) != len(references):
        raise ValueError(f"{len(predictions)} predictions but {len(references)} reference sets")
    if not predictions:
        raise ValueError("nothing to score")
    gts = {i: list(refs) for i, refs in enumerate(references)}
    res = {i: [pred] for i, pred in enumerate(predictions)}
    return gts, res


def _one_line(text: str) -> str:
    return " ".join(text.split())


def ngram_scores(
    predictions: Sequence[str], references: Sequence[Sequence[str]]
) -> dict[str, float]:
    """BLEU-1..4, METEOR, ROUGE_L and CIDEr (x100) of strings as given (no tokenizer)."""
    from pycocoevalcap.bleu.bleu import Bleu
    from pycocoevalcap.cider.cider import Cider
    from pycocoevalcap.rouge.rouge import Rouge

    gts, res = _corpora(predictions, references)
    scorer = meteor()
    with contextlib.redirect_stdout(io.StringIO()):  # Bleu prints its length statistics
        bleu, _ = Bleu(4).compute_score(gts, res)
    rouge, _ = Rouge().compute_score(gts, res)
    cider, _ = Cider().compute_score(gts, res)
    # METEOR's stdio protocol is line-based: one line per string, single spaces (as LEO's wrapper).
    meteor_score, _ = scorer.compute_score(
        {i: [_one_line(r) for r in refs] for i, refs in gts.items()},
        {i: [_one_line(hyp[0])] for i, hyp in res.items()},
    )
    values = [*bleu, meteor_score, rouge, cider]
    return {key: 100.0 * float(v) for key, v in zip(NGRAM_KEYS, values, strict=True)}


def spice_unavailable() -> str | None:
    """Why SPICE cannot run here (None when it can): Java and the CoreNLP 3.6.0 jars."""
    if shutil.which("java") is None:
        return "no Java runtime on PATH"
    import pycocoevalcap.spice

    lib = Path(pycocoevalcap.spice.__file__).parent / "lib"
    missing = [jar for jar in SPICE_JARS if not (lib / jar).is_file()]
    if missing:
        return (
            f"Stanford CoreNLP jars missing from pycocoevalcap/spice/lib ({', '.join(missing)});"
            " pycocoevalcap downloads them on first use, which needs the network"
        )
    return None


def spice_score(
    predictions: Sequence[str], references: Sequence[Sequence[str]]
) -> tuple[float | None, str]:
    """(SPICE x100 or None, status): "ok", or "unavailable: <reason>"; never raises for SPICE."""
    reason = spice_unavailable()
    if reason is None:
        from pycocoevalcap.spice.spice import Spice

        gts, res = _corpora(predictions, references)
        try:
            value, _ = Spice().compute_score(gts, res)
            return 100.0 * float(value), "ok"
        except (subprocess.CalledProcessError, OSError, ValueError) as err:
            reason = f"SPICE failed ({err.__class__.__name__}: {err})"
    return None, f"unavailable: {reason}"
