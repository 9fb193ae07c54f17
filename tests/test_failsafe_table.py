"""The failsafe table is one table: docs/companion.md shows exactly the rows of
companion/failsafe_table.py, and every row's reaction is one Pilot.react carries out."""

from __future__ import annotations

import inspect
from pathlib import Path

from companion import failsafe_table
from companion.failsafe_table import FAILSAFE_TABLE, Condition, Reaction
from companion.pilot import Pilot

DOC = Path(__file__).resolve().parents[1] / "docs" / "companion.md"


def _doc_rows() -> list[str]:
    text = DOC.read_text()
    begin, end = "<!-- failsafe-table:begin -->", "<!-- failsafe-table:end -->"
    assert begin in text and end in text, f"{DOC}: the failsafe table's markers are missing"
    block = text.split(begin, 1)[1].split(end, 1)[0]
    return [line for line in block.strip().splitlines()[2:]]  # without the header and its rule


def test_docs_show_the_code_table_row_for_row():
    assert _doc_rows() == failsafe_table.markdown_rows()


def test_every_condition_has_a_row_and_every_row_is_used_by_the_pilot():
    assert set(FAILSAFE_TABLE) == set(Condition)
    source = inspect.getsource(Pilot)
    for cond in Condition:
        assert f"Condition.{cond.name}" in source, f"{cond} is in the table but no pilot code reacts to it"


def test_every_reaction_is_carried_out_by_react():
    body = inspect.getsource(Pilot.react)
    for r in Reaction:
        if r is not Reaction.PILOT_OVERRIDE:  # the else branch
            assert f"Reaction.{r.name}" in body
