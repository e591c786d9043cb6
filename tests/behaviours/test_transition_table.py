"""The transition table in docs/behaviours.md is the code's (behaviours.transitions.TRANSITIONS)."""

from __future__ import annotations

from pathlib import Path

import pytest

from escort_robot.behaviours import TRANSITIONS, Rule, Trigger, render_markdown
from escort_robot.behaviours.transitions import TABLE_HEADER, rule_cells
from escort_robot.types import Mode

TABLE_DOC = Path(__file__).parents[2] / "docs" / "behaviours.md"
BEGIN, END = "<!-- transitions:begin -->", "<!-- transitions:end -->"


def _table_rows(markdown: str) -> list[tuple[str, ...]]:
    """Cells of every Markdown table row, header and separator rows included."""
    rows = []
    for line in markdown.splitlines():
        line = line.strip()
        if line.startswith("|") and line.endswith("|"):
            rows.append(tuple(cell.strip() for cell in line[1:-1].split("|")))
    return rows


def _doc_block() -> str:
    text = TABLE_DOC.read_text(encoding="utf-8")
    assert text.count(BEGIN) == 1 and text.count(END) == 1, f"{TABLE_DOC} needs one pair of markers"
    start, end = text.index(BEGIN) + len(BEGIN), text.index(END)
    assert start < end, f"{BEGIN} must come before {END} in {TABLE_DOC}"
    return text[start:end]


def test_documented_table_matches_the_code() -> None:
    rows = _table_rows(_doc_block())
    assert rows, f"no transition table between the markers in {TABLE_DOC}"
    assert rows[0] == TABLE_HEADER
    assert all(set(cell) <= set("-:") for cell in rows[1]), "second row must be the separator"
    documented = rows[2:]
    coded = [rule_cells(r) for r in TRANSITIONS]
    missing = [r for r in coded if r not in documented]
    extra = [r for r in documented if r not in coded]
    assert not missing and not extra, (
        f"docs/behaviours.md and behaviours/transitions.py disagree.\n"
        f"  in the code, not the doc: {missing}\n  in the doc, not the code: {extra}\n"
        "Regenerate the block with behaviours.transitions.render_markdown()."
    )
    assert documented == coded, (
        "same rows, different order: regenerate the docs/behaviours.md block"
    )


def test_render_round_trips_and_names_every_mode() -> None:
    rows = _table_rows(render_markdown())
    assert rows[2:] == [rule_cells(r) for r in TRANSITIONS]
    modes = {cell for row in rows[2:] for cell in row[:2]}
    assert modes == {m.value for m in Mode}, "a mode nobody enters or leaves"


def test_render_refuses_a_cell_that_would_break_the_table() -> None:
    bad = Rule(Mode.IDLE, Mode.ACQUIRING, Trigger.START, "start | go")
    with pytest.raises(ValueError, match="must not contain"):
        render_markdown([bad])


def test_rules_are_unique() -> None:
    keys = [(r.from_mode, r.to_mode, r.trigger) for r in TRANSITIONS]
    assert len(keys) == len(set(keys))


def test_readme_links_the_table() -> None:
    readme = (Path(__file__).parents[2] / "README.md").read_text(encoding="utf-8")
    assert "(docs/behaviours.md)" in readme, "README.md must link the transition table"
