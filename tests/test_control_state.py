"""The companion's control state machine (companion.control_state), table-driven: each row feeds a
sequence of moves through the public interface and checks the state and stage reached, or that a
move the table does not list is refused. No network, no clock."""

from __future__ import annotations

import pytest

from companion.control_state import (
    BACK_TO_STAGE,
    CONTROL_MOVES,
    STAGES,
    ControlState,
    Resume,
    State,
    TransitionError,
    transition_table,
)

S = State
RESUME = Resume(since_v=1.0)
TO_MISSION = [("advance", S.PREPARE), ("advance", S.TO_START), ("advance", S.MISSION)]


def run(steps):
    """Apply ``steps`` ((kind, target) pairs) to a fresh machine; returns it and its log."""
    logged = []
    m = ControlState(log=lambda kind, **d: logged.append((kind, d)))
    for kind, target in steps:
        if kind == "advance":
            m.go(target, "test")
        else:
            m.go(target, "test", resume=RESUME if target is S.RESUMING else None,
                 cause="pilot_override" if kind == "takeover" else None)
    return m, logged


# (name, steps, expected state, expected stage)
ROWS = [
    ("the nominal flight", [*TO_MISSION, ("advance", S.ENDING), ("advance", S.DONE)], S.DONE, S.DONE),
    ("link lost in the mission and back", [*TO_MISSION, ("go", S.LINK_LOST), ("go", BACK_TO_STAGE)],
     S.MISSION, S.MISSION),
    ("link lost while flying to the start, back there", [*TO_MISSION[:2], ("go", S.LINK_LOST), ("go", BACK_TO_STAGE)],
     S.TO_START, S.TO_START),
    ("link lost before flying, back to PREPARE", [("advance", S.PREPARE), ("go", S.LINK_LOST), ("go", BACK_TO_STAGE)],
     S.PREPARE, S.PREPARE),
    ("the episode starts while the link is lost, and the link returns to it",
     [*TO_MISSION[:2], ("go", S.LINK_LOST), ("advance", S.MISSION), ("go", BACK_TO_STAGE)], S.MISSION, S.MISSION),
    ("fallback during the loss, resumed", [*TO_MISSION, ("go", S.LINK_LOST), ("go", S.RESUMING), ("go", BACK_TO_STAGE)],
     S.MISSION, S.MISSION),
    ("fallback after a pause of our stream, resumed", [*TO_MISSION, ("go", S.RESUMING), ("go", BACK_TO_STAGE)],
     S.MISSION, S.MISSION),
    ("link lost again while resuming", [*TO_MISSION, ("go", S.LINK_LOST), ("go", S.RESUMING), ("go", S.LINK_LOST)],
     S.LINK_LOST, S.MISSION),
    ("resume failed", [*TO_MISSION, ("go", S.RESUMING), ("go", S.PASSIVE)], S.PASSIVE, S.MISSION),
    ("pilot takeover in the mission", [*TO_MISSION, ("takeover", S.PASSIVE)], S.PASSIVE, S.MISSION),
    ("taken over during the takeoff", [("advance", S.PREPARE), ("takeover", S.PASSIVE)], S.PASSIVE, S.PREPARE),
    ("passive: the stage still moves on to the end",
     [*TO_MISSION, ("takeover", S.PASSIVE), ("advance", S.ENDING), ("advance", S.DONE)], S.PASSIVE, S.DONE),
    ("the mission ends while resuming: the resume is dropped",
     [*TO_MISSION, ("go", S.RESUMING), ("advance", S.ENDING)], S.ENDING, S.ENDING),
    ("the mission ends while the link is lost, the link comes back",
     [*TO_MISSION, ("go", S.LINK_LOST), ("advance", S.ENDING), ("go", BACK_TO_STAGE)], S.ENDING, S.ENDING),
]


@pytest.mark.parametrize("steps, state, stage", [r[1:] for r in ROWS], ids=[r[0] for r in ROWS])
def test_moves_reach_the_expected_state(steps, state, stage):
    m, logged = run(steps)
    assert (m.state, m.stage) == (state, stage)
    assert len(logged) == len(steps)  # every transition logged ...
    assert all(kind == "control_state" and d["reason"] for kind, d in logged)  # ... with its reason
    assert logged[-1][1]["to"] == state.name
    assert (m.resume is not None) == (state is S.RESUMING)


# (name, steps that are allowed, the refused move)
REFUSED = [
    ("PASSIVE is for ever: no resume", [*TO_MISSION, ("takeover", S.PASSIVE)], ("go", S.RESUMING)),
    ("PASSIVE is for ever: no return to the stage", [*TO_MISSION, ("takeover", S.PASSIVE)], ("go", BACK_TO_STAGE)),
    ("PASSIVE is for ever: a link loss does not leave it", [*TO_MISSION, ("go", S.PASSIVE)], ("go", S.LINK_LOST)),
    ("no resume before flying", [("advance", S.PREPARE), ("go", S.LINK_LOST)], ("go", S.RESUMING)),
    ("no resume without a link loss or a pause (from PREPARE)", [("advance", S.PREPARE)], ("go", S.RESUMING)),
    ("the stage never goes back", [*TO_MISSION], ("advance", S.TO_START)),
    ("no stage is skipped", [("advance", S.PREPARE)], ("advance", S.MISSION)),
    ("no return to the stage from the stage", [*TO_MISSION], ("go", BACK_TO_STAGE)),
    ("no link loss once DONE", [*TO_MISSION, ("advance", S.ENDING), ("advance", S.DONE)], ("go", S.LINK_LOST)),
]


@pytest.mark.parametrize("steps, refused", [r[1:] for r in REFUSED], ids=[r[0] for r in REFUSED])
def test_moves_the_table_does_not_list_are_refused(steps, refused):
    m, logged = run(steps)
    before = (m.state, m.stage, len(logged))
    with pytest.raises(TransitionError):
        run([*steps, refused])
    assert (m.state, m.stage, len(logged)) == before


def test_a_resume_comes_only_with_resuming():
    m, _ = run(TO_MISSION)
    with pytest.raises(TransitionError, match="resume"):
        m.go(S.RESUMING, "no resume given")
    with pytest.raises(TransitionError, match="resume"):
        m.go(S.LINK_LOST, "a resume given", resume=RESUME)
    assert m.state is S.MISSION


@pytest.mark.parametrize("state, streams, commands, sends", [
    (S.MISSION, True, True, True), (S.RESUMING, True, True, True), (S.TO_START, True, True, False),
    (S.LINK_LOST, False, False, False), (S.PASSIVE, False, False, False)])
def test_what_each_state_allows(state, streams, commands, sends):
    steps = {S.MISSION: TO_MISSION, S.TO_START: TO_MISSION[:2], S.RESUMING: [*TO_MISSION, ("go", S.RESUMING)],
             S.LINK_LOST: [*TO_MISSION, ("go", S.LINK_LOST)], S.PASSIVE: [*TO_MISSION, ("go", S.PASSIVE)]}[state]
    m, _ = run(steps)
    assert (m.streams, m.may_command, m.sends_decisions) == (streams, commands, sends)
    assert m.flying == (state is not S.PASSIVE)


def test_passive_cause_tells_a_takeover_from_a_failsafe():
    taken, _ = run([*TO_MISSION, ("takeover", S.PASSIVE)])
    gave_up, _ = run([*TO_MISSION, ("go", S.PASSIVE)])
    assert taken.taken_over and taken.passive_cause == "pilot_override"
    assert not gave_up.taken_over and gave_up.passive_cause == "failsafe_passive"


def test_the_documented_table_is_the_code_table():
    """docs/companion.md lists every move of the code's table, and no other."""
    with open("docs/companion.md", encoding="utf-8") as f:
        doc = f.read()
    section = doc.split("## Control states", 1)[1].split("\n## ", 1)[0]
    cells = [[c.strip() for c in line.strip("|").split("|")] for line in section.splitlines()
             if line.startswith("| `")]
    rows = {(a.strip("`"), b.strip("`")) for a, b, *_ in cells if b.startswith("`")}  # from | to | why
    expected = {(a, b) for a, b, _ in transition_table()}
    assert rows == expected
    assert len(transition_table()) == len(STAGES) - 1 + len(CONTROL_MOVES)
