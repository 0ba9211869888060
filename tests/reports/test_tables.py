"""The paper-layout tables: cell lookup, missing cells, and the published rows' consistency."""

from __future__ import annotations

from pipeline.metrics import tables


def test_lookup_follows_dotted_keys_and_skips_non_numbers():
    metrics = {"LLM-Match": {"Overall": 41.8}, "EM@1": 3, "protocol": "leo", "flag": True}
    assert tables.lookup(metrics, "LLM-Match.Overall") == 41.8
    assert tables.lookup(metrics, "EM@1") == 3.0
    assert tables.lookup(metrics, "protocol") is None
    assert tables.lookup(metrics, "flag") is None
    assert tables.lookup(metrics, "LLM-Match.Counting") is None
    assert tables.lookup(metrics, "EM@1.x") is None


def test_markdown_table_prints_a_dash_for_a_missing_cell():
    columns = (("scanqa", "EM@1", "A"), ("sqa3d", "EM@1", "B"))
    text = tables.markdown_table(columns, [("row", {"scanqa": {"EM@1": 17.14}})])
    assert text.splitlines() == ["| Method | A | B |", "|---|---:|---:|", "| row | 17.1 | – |"]


def _cells(node, prefix=""):
    for key, value in node.items():
        if isinstance(value, dict):
            yield from _cells(value, f"{prefix}{key}.")
        else:
            yield f"{prefix}{key}", value


def test_every_published_number_lands_in_a_printed_column():
    """A typo in paper_results.yaml would silently drop a number; every cell must be shown."""
    paper = tables.paper_results()
    from pipeline.stages.ablate import COLUMNS as ABLATION

    printed = {
        "table1": {(d, k) for d, k, _ in tables.TABLE1},
        "table2": {(d, k) for d, k, _ in tables.TABLE2},
        "token_count": {(d, k) for d, k, _ in ABLATION},
        "sampler": {(d, k) for d, k, _ in paper["sampler"]["columns"]},  # its own columns
    }
    count = 0
    for section, keys in printed.items():
        for row in paper[section]["rows"]:
            for dataset in {"scanqa", "sqa3d", "msqa", "table3"} & set(row):
                for key, value in _cells(row[dataset]):
                    assert (dataset, key) in keys, (section, row, key)
                    assert 0 <= value <= 102, (section, row, key, value)  # LEO: CIDEr 101.4
                    count += 1
    # every published cell of Tables 1 (21 rows), 2 (5 x 7), 4 (2 x 6) and 3 (4 x 5)
    assert count == 95 + 35 + 12 + 20


def test_published_rows_match_the_papers_headline_cells():
    """Spot checks against the paper's text: SplatTalk zero-shot, the Table 3 caveat."""
    paper = tables.paper_results()
    (splattalk,) = [r for r in paper["table1"]["rows"] if r["label"] == "SplatTalk (zero-shot)"]
    assert splattalk["sqa3d"] == {"EM@1": 26.1, "EM@1-R": 41.3}
    (entropy,) = [r for r in paper["sampler"]["rows"] if r["label"] == "Entropy"]
    # the column printed "ROUGE" holds Table 1's CIDEr, the one printed "SPICE" its METEOR
    assert entropy["scanqa"]["ROUGE_L"] == splattalk["scanqa"]["CIDEr"]
    assert entropy["scanqa"]["SPICE"] == splattalk["scanqa"]["METEOR"]
    for row in paper["sampler"]["rows"]:
        cells = [row["scanqa"][k] for k in ("EM@1", "METEOR", "ROUGE_L", "SPICE")]
        assert abs(sum(cells) / 4 - row["table3"]["Avg"]) < 0.01, row
    assert "not re-checked" not in paper["source"] and "(paper)" in tables.paper_label(entropy)


SETTINGS = tables.RunSettings(model="tiny", sampler="entropy", n_blocks=2, lora=False)


def _msqa(means: dict, unscored: dict, failures: int, synthetic: int = 4) -> dict:
    counts = dict.fromkeys(tables.llm_match.COLUMNS, 2)
    return {"msqa": {"protocol": "llm-match", "n": 12, "LLM-Match": means, "counts": counts,
                     "unscored": unscored, "parse_failures": failures, "judge": "tiny",
                     "visual_blocks": 2, "synthetic_scenes": synthetic}}


def _row(text: str) -> list[str]:
    """The cells of this run's Table 2 row."""
    table2 = text.split("## Table 2")[1].splitlines()
    line = next(line for line in table2 if line.startswith("| **this run**"))
    return [cell.strip() for cell in line.strip("|").split("|")]


def test_an_unscored_llm_match_prints_na_with_the_count_never_zero():
    none = dict.fromkeys((*tables.llm_match.COLUMNS, "Overall"), None)
    results = _msqa(none, dict.fromkeys(tables.llm_match.COLUMNS, 2), failures=12)
    row = _row(tables.render(results, SETTINGS, "val"))
    assert row[1:] == ["n/a (2 of 2 unscored)"] * 6 + ["n/a (12 of 12 unscored)"]


def test_a_partly_scored_column_says_how_many_were_left_out():
    means = dict.fromkeys((*tables.llm_match.COLUMNS, "Overall"), 50.0) | {"Counting": None}
    unscored = dict.fromkeys(tables.llm_match.COLUMNS, 0) | {"Counting": 2, "Spatial": 1}
    row = _row(tables.render(_msqa(means, unscored, failures=3), SETTINGS, "val"))
    assert row[1:3] == ["n/a (2 of 2 unscored)", "50.0"]
    assert row[4] == "50.0 (1 of 2 unscored)" and row[7] == "50.0 (3 of 12 unscored)"


def test_a_synthetic_run_is_a_smoke_test_in_its_own_table_above_the_papers():
    means = dict.fromkeys((*tables.llm_match.COLUMNS, "Overall"), 50.0)
    clean = dict.fromkeys(tables.llm_match.COLUMNS, 0)
    text = tables.render(_msqa(means, clean, failures=0), SETTINGS, "val")
    assert "smoke test on the demo's synthetic rooms" in text
    ours, paper = text.split("### Table 2: MSR3D (LLM-Match), the paper's rows")
    assert "(paper)" not in ours.split("## Table 2")[1] and "**this run**" not in paper
    assert "cannot be compared with them" in paper and "(smoke test, synthetic rooms)" in ours
    assert "GPT-4o" in paper  # the judge note stays
    real = tables.render(_msqa(means, clean, failures=0, synthetic=0), SETTINGS, "val")
    assert "smoke test" not in real and "### Table 1: ScanQA and SQA3D, the paper's rows" in real
