"""docs/released.md's table of released-mode departures is the complete list: every
released-mode switch (a params field declared with `param(..., released=...)`) has its row,
the row's values are the code's and the paper profiles', and a switch the paper profile
leaves at another value than the released one is named there as a remaining difference."""

from __future__ import annotations

import dataclasses
import itertools
import re
from pathlib import Path
from typing import Any

import pytest
import yaml
from profile_sections import load_sections

from pipeline.cli import params_classes
from pipeline.core.params import field_specs

ROOT = Path(__file__).resolve().parents[1]
HEADING = "## Every released-mode departure"
COLUMNS = ["departure", "param", "ours (default)", "official", "paper profile",
           "follows the official"]  # fmt: skip
PAPER_PROFILES = ["paper", "paper-0.5b"]


@dataclasses.dataclass(frozen=True)
class Switch:
    """A released-mode switch: its dotted name, default and released value."""

    name: str
    default: Any
    released: Any


def switches(cls: type, prefix: str) -> list[Switch]:
    """The switches of params dataclass `cls` and of the dataclasses nested in it."""
    found = []
    for f in dataclasses.fields(cls):
        kind = field_specs(cls)[f.name][0]
        if dataclasses.is_dataclass(kind):
            found += switches(kind, f"{prefix}{f.name}.")
        elif "released" in f.metadata:
            default = f.default_factory() if f.default is dataclasses.MISSING else f.default
            found.append(Switch(prefix + f.name, default, f.metadata["released"]))
    return found


def declared() -> dict[str, Switch]:
    sections, _ = params_classes()
    return {s.name: s for name, cls in sections.items() for s in switches(cls, f"{name}.")}


def table_rows() -> list[dict[str, str]]:
    """The table under HEADING, one dict per row by COLUMNS (`\\|` is a pipe in a cell)."""
    lines = (ROOT / "docs" / "released.md").read_text().split(HEADING, 1)[1].splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    table = itertools.takewhile(lambda line: line.startswith("|"), lines[start:])
    cells = [[c.strip() for c in re.split(r"(?<!\\)\|", line)[1:-1]] for line in table]
    assert cells[0] == COLUMNS and set("".join(cells[1])) == {"-"}, "the table's header"
    return [dict(zip(COLUMNS, row, strict=True)) for row in cells[2:]]


def literal(cell: str) -> Any:
    """A backquoted YAML value of the table (`null`, `0`, `{}`, `draw`)."""
    assert re.fullmatch(r"`[^`]+`", cell), f"not one backquoted value: {cell!r}"
    return yaml.safe_load(cell[1:-1])


def resolved(loaded: dict[str, Any], name: str) -> Any:
    section, *path = name.split(".")
    value = loaded[section]
    for part in path:
        value = getattr(value, part)
    return value


@pytest.fixture(scope="module")
def rows() -> dict[str, dict[str, str]]:
    by_param = {}
    for row in table_rows():
        if row["param"] != "-":
            name = literal(row["param"])
            assert name not in by_param, f"{name} has two rows"
            by_param[name] = row
        else:
            assert row["follows the official"].startswith("no"), row["departure"]
    return by_param


def test_the_table_names_every_switch_and_only_switches(rows):
    assert set(rows) == set(declared())


def test_the_table_gives_each_switchs_default_and_released_value(rows):
    for name, switch in declared().items():
        row = rows[name]
        assert literal(row["official"]) == switch.released, name
        if row["ours (default)"].startswith("`"):
            assert literal(row["ours (default)"]) == switch.default, name


@pytest.mark.parametrize("profile", PAPER_PROFILES)
def test_the_paper_profile_is_released_except_where_the_table_says_no(rows, profile):
    loaded = load_sections(ROOT / "profiles" / f"{profile}.yaml")
    for name, switch in declared().items():
        value, row = resolved(loaded, name), rows[name]
        assert literal(row["paper profile"]) == value, f"{profile}: {name} is {value!r}"
        follows = row["follows the official"]
        if value != switch.released:  # an `ours` behaviour: only as a remaining difference
            assert follows.startswith("no"), f"{profile}: {name} = {value!r} is not released"
        else:
            assert follows.startswith("yes"), f"{profile}: {name} follows the released code"
