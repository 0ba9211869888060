"""LLM-Match: mark parsing, the mark -> score map on real OpenEQA marks, MSQA's merged columns
on a hand-made file with a fake judge, and the tiny model as a real judge end to end."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from pipeline.metrics import llm_match
from pipeline.metrics.judge import load_judge
from pipeline.metrics.score import ScoreParams, score
from pipeline.stages import make_tiny_vlm as tiny_vlm
from pipeline.stages.score import run


@pytest.mark.parametrize(
    ("reply", "mark"),
    [
        ("5", 5),
        ("Your mark: 4", 4),
        ("4/5", 4),
        ("I would give 0, no, 3.", 3),
        ("10 out of 10", None),
        ("no idea", None),
        ("", None),
    ],
)
def test_parse_mark_takes_the_first_integer_from_1_to_5(reply: str, mark: int | None):
    assert llm_match.parse_mark(reply) == mark


def test_real_openeqa_marks_map_to_their_published_aggregate(fixtures: Path):
    marks = json.loads((fixtures / "openeqa_gpt4o_dry_run_llm_match_scores.json").read_text())
    scores = [llm_match.mark_score(m) for m in marks.values()]
    assert [llm_match.mark_score(m) for m in (1, 2, 3, 4, 5)] == [0, 25, 50, 75, 100]
    assert sum(scores) / len(scores) == 75.0  # OpenEQA's mean(100 * (s - 1) / 4)


def test_a_fake_judge_replaying_the_real_marks_gives_75(fixtures: Path):
    marks = json.loads((fixtures / "openeqa_gpt4o_dry_run_llm_match_scores.json").read_text())
    preds = json.loads((fixtures / "openeqa_gpt4o_dry_run_predictions.json").read_text())
    truth = {
        g["question_id"]: g
        for g in json.loads((fixtures / "openeqa_v0_gt_for_dry_run.json").read_text())
    }
    by_question = {truth[p["question_id"]]["question"]: marks[p["question_id"]] for p in preds}
    items = [
        llm_match.Item(
            truth[p["question_id"]]["question"],
            p["answer"],
            truth[p["question_id"]]["answer"],
            "attribute",
        )
        for p in preds
    ]

    def judge(prompt: str) -> str:
        question = re.findall(r"^Question: (.*)$", prompt, re.MULTILINE)[-1]
        return f"Your mark: {by_question[question]}"

    result = llm_match.llm_match(items, judge)
    assert result["LLM-Match"]["Overall"] == 75.0
    assert result["LLM-Match"]["Attributes"] == 75.0
    assert result["parse_failures"] == 0


def test_a_judge_that_never_gives_a_mark_leaves_every_mean_unset():
    items = [llm_match.Item("q?", "a", "t", "counting"), llm_match.Item("q?", "a", "t", "refer")]
    result = llm_match.llm_match(items, lambda _: "I cannot grade this.")
    assert result["LLM-Match"] == dict.fromkeys((*llm_match.COLUMNS, "Overall"), None)
    assert result["parse_failures"] == 2
    assert result["unscored"] == dict.fromkeys(llm_match.COLUMNS, 0) | {"Counting": 1, "Spatial": 1}


def test_the_prompt_holds_the_three_texts_once_and_leaves_braces_alone():
    template = llm_match.prompt_template()
    for name in llm_match.PLACEHOLDERS:
        assert template.count("{" + name + "}") == 1
    prompt = llm_match.judge_prompt("What is {answer}?", "a {ground_truth}", "two")
    assert prompt.endswith(
        "Question: What is {answer}?\nAnswer: a {ground_truth}\nGround Truth: two\nYour mark:\n"
    )


# Hand-made MSQA file: the prediction spells the mark the fake judge gives; "?" gets no mark.
MSQA = [
    ("counting", "5"),
    ("counting", "1"),
    ("Existence", "4"),
    ("attribute", "5"),
    ("description", "2"),
    ("spatial relationship", "3"),
    ("refer", "?"),
    ("navigation", "4"),
    ("affordance", "1"),
    ("room type", "5"),
]


def write_msqa(tmp_path: Path, rows: list[tuple[str, str]] = MSQA) -> tuple[Path, Path]:
    annotations = tmp_path / "msqa_scannet_test.json"
    records = [
        {
            "index": i,
            "scan_id": "scene0000_00",
            "situation": "I am sitting.",
            "question": f"Question {i}?",
            "answers": [f"truth {i}", "other"],
            "type": qtype,
        }
        for i, (qtype, _) in enumerate(rows)
    ]
    annotations.write_text(json.dumps(records))
    predictions = tmp_path / "answers.jsonl"
    predictions.write_text(
        "".join(
            json.dumps({"question_id": str(i), "prediction": f"mark {m}"}) + "\n"
            for i, (_, m) in enumerate(rows)
        )
    )
    return predictions, annotations


def test_msqa_aggregation_per_merged_column_and_weighted_overall(tmp_path: Path):
    predictions, annotations = write_msqa(tmp_path)
    prompts = []

    def judge(prompt: str) -> str:
        prompts.append(prompt)
        return re.findall(r"^Answer: mark (.*)$", prompt, re.MULTILINE)[-1]

    metrics = score("msqa", predictions, annotations, judge=judge, judge_name="fake")
    assert metrics["LLM-Match"] == {
        "Counting": 50.0,  # (100 + 0) / 2
        "Existence": 75.0,
        "Attributes": 62.5,  # attribute 100, description 25
        "Spatial": 50.0,  # spatial 50; refer unparsed: left out, not scored 0
        "Navigation": 75.0,
        "Others": 50.0,  # affordance 0, room type 100
        "Overall": 525 / 9,  # the mean of the nine scored items, not of the six columns
    }
    assert metrics["counts"] == {
        "Counting": 2,
        "Existence": 1,
        "Attributes": 2,
        "Spatial": 2,
        "Navigation": 1,
        "Others": 2,
    }
    assert metrics["parse_failures"] == 1
    assert metrics["unscored"] == dict.fromkeys(llm_match.COLUMNS, 0) | {"Spatial": 1}
    assert metrics["n"] == 10 and metrics["protocol"] == "llm-match" and metrics["judge"] == "fake"
    assert "Question: Question 3?\nAnswer: mark 5\nGround Truth: truth 3\n" in prompts[3]


def test_msqa_exact_match_uses_only_the_first_answer(tmp_path: Path):
    _, annotations = write_msqa(tmp_path)
    predictions = tmp_path / "exact.jsonl"
    texts = {"0": "Truth 0.", "1": "other", "2": "truth", "3": "nothing"}
    predictions.write_text(
        "".join(json.dumps({"question_id": q, "prediction": p}) + "\n" for q, p in texts.items())
    )
    metrics = score("msqa", predictions, annotations, judge=lambda _: "5", judge_name="fake")
    # "Truth 0." cleans to the first answer (EM); "other" equals only the second answer, which
    # MSR3D ignores; "truth" is contained in "truth 2" (EM-R only); "nothing" misses.
    assert (metrics["EM@1"], metrics["EM@1-R"]) == (25.0, 50.0)
    assert metrics["em_protocol"] == "leo" and metrics["LLM-Match"]["Overall"] == 100.0


@pytest.fixture(scope="module")
def tiny_judge_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    corpus = tmp_path_factory.mktemp("corpus") / "qa.txt"
    corpus.write_text("How many chairs are there?\ntwo\nYour mark: 5\nWhat color is it?\nbrown\n")
    return tiny_vlm.run(tiny_vlm.TinyVLMParams(), corpus, tmp_path_factory.mktemp("m") / "tiny")


def test_the_tiny_model_judges_end_to_end(tmp_path: Path, tiny_judge_dir: Path):
    predictions, annotations = write_msqa(tmp_path, MSQA[:3])
    judge = load_judge(str(tiny_judge_dir), device="cpu", max_new_tokens=4)
    reply = judge(llm_match.judge_prompt("How many chairs?", "two", "two"))
    assert isinstance(reply, str) and reply == judge(
        llm_match.judge_prompt("How many chairs?", "two", "two")
    )  # greedy: the same reply twice
    params = ScoreParams(judge=str(tiny_judge_dir), judge_max_new_tokens=4)
    out = tmp_path / "msqa.json"
    metrics = run(params, "msqa", predictions, annotations, out, device="cpu")
    assert json.loads(out.read_text()) == metrics and metrics["judge"] == str(tiny_judge_dir)
    assert metrics["n"] == 3 and 0 <= metrics["parse_failures"] <= 3
    assert metrics["counts"]["Counting"] == 2 and metrics["counts"]["Existence"] == 1
    assert all(v is None or 0 <= v <= 100 for v in metrics["LLM-Match"].values())


def test_any_causal_lm_can_judge(tmp_path: Path, tiny_judge_dir: Path):
    from transformers import AutoTokenizer, Qwen2Config, Qwen2ForCausalLM

    tokenizer = AutoTokenizer.from_pretrained(tiny_judge_dir)
    config = Qwen2Config(
        vocab_size=len(tokenizer),
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=1,
        num_attention_heads=2,
        num_key_value_heads=1,
    )
    Qwen2ForCausalLM(config).save_pretrained(tmp_path / "lm")
    tokenizer.save_pretrained(tmp_path / "lm")
    judge = load_judge(str(tmp_path / "lm"), device="cpu", max_new_tokens=3)
    assert isinstance(judge(llm_match.judge_prompt("How many chairs?", "two", "two")), str)
