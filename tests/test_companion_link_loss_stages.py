"""A link loss outside the decision loop is seen as fast as inside it: a blackout of the mock's link
during the pre-flight steps, the takeoff, the flight to the start cell or the landing puts the
companion in LINK_LOST within ``failsafe.heartbeat_timeout_s`` of vehicle time, as in the mission
(docs/companion.md, "Failsafe table"). Lockstep demos (the barrier's TIMESYNC passes the fault
layer, so vehicle time moves through the blackout and each run is the same at any machine load)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from sim.e2e.demo import DemoOptions, run_demo

ROOT = Path(__file__).resolve().parents[1]
BATTERIES_WH = [21.0, 21.2, 21.4]  # short episodes (reserve 20 Wh)
HEARTBEAT_TIMEOUT_S = 1.5  # scenario-1's failsafe.heartbeat_timeout_s
TICK_S = 0.1  # the demo's lockstep tick
LINK_LOST_WINDOW_S = 4.0  # (command_retries + 1) x command_timeout_s: a wait outside the flight gives up


def _mission(tmp_path: Path, start_cell=None) -> Path:
    data = yaml.safe_load((ROOT / "mission_configs" / "scenario-1.yaml").read_text())
    assert data["failsafe"]["heartbeat_timeout_s"] == HEARTBEAT_TIMEOUT_S
    data["deployment"]["start_cell"] = start_cell
    tmp_path.mkdir(parents=True, exist_ok=True)
    p = tmp_path / "scenario-1-stage.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def _events(out, source):
    return [e for e in out["e2e"]["events"] if e.get("source") == source]


def _fly(tmp_path, blackout: str, start_cell=None, home_cell=None) -> tuple[list, list, dict]:
    out = run_demo(DemoOptions(mission_path=_mission(tmp_path, start_cell), flavour="px4", seed=0,
                               batteries_wh=BATTERIES_WH, faults=f"blackout={blackout}", log_dir=tmp_path / "logs",
                               timeout_s=240.0, mock_home_cell=home_cell))
    return _events(out, "companion"), _events(out, "mock"), out


def _lost_at(companion) -> float:
    lost = [e for e in companion if e.get("event") == "failsafe_heartbeat_lost"]
    assert lost, [e.get("event") for e in companion]
    return lost[0]["t_vehicle_s"]


def _first(events, name):
    return next((e for e in events if e.get("event") == name), None)


@pytest.mark.parametrize("stage, start_s", [("pre-flight", 0.5), ("takeoff", 5.0)])
def test_link_lost_before_the_flight_is_seen_at_once_and_ends_the_wait(tmp_path, stage, start_s):
    """Pre-flight (the parameter reads after PREPARE at 0.1 s) and takeoff (4.2-9 s): the loss
    within the heartbeat timeout, then the wait gives up after the command window, not after 10 s."""
    companion, mock, _out = _fly(tmp_path, f"{start_s}:60")
    lost = _lost_at(companion)
    assert start_s < lost <= start_s + HEARTBEAT_TIMEOUT_S + 2 * TICK_S
    failure = _first(companion, "flight_failure")
    assert failure is not None and "HEARTBEAT was lost" in failure["detail"], failure
    assert failure["t_vehicle_s"] - lost <= LINK_LOST_WINDOW_S + 2 * TICK_S
    assert _first(companion, "episode_start") is None
    if stage == "pre-flight":
        assert _first(mock, "armed") is None  # nothing more was commanded: never armed


def test_link_lost_on_the_way_to_the_start_cell_is_seen_at_once_and_the_flight_goes_on(tmp_path):
    """TO_START is flying: the companion waits for the link as the decision loop does; PX4's
    reported fallback (the mock's Position, with its failsafe report) is resumed and the mission
    completes. The mock's home is over cell 0, the start cell is [2, 2]: two diagonal hops from
    in_control at 10 s."""
    companion, _mock, out = _fly(tmp_path, "11.0:3", start_cell=[2, 2], home_cell=0)
    in_control = _first(companion, "in_control")
    episode_start = _first(companion, "episode_start")
    assert in_control is not None and in_control["t_vehicle_s"] < 11.0 < episode_start["t_vehicle_s"]
    lost = _lost_at(companion)
    assert 11.0 < lost <= 11.0 + HEARTBEAT_TIMEOUT_S + 2 * TICK_S
    assert _first(companion, "failsafe_cleared") is not None
    assert out["e2e"]["completed"] is True


def test_link_lost_during_the_landing_is_seen_at_once_and_the_wait_ends(tmp_path):
    """The landing (the last rUAV leaves at ~140 s with these batteries): LINK_LOST within the
    timeout, then the companion stops waiting for the touchdown (the vehicle lands by itself)."""
    clean = _fly(tmp_path / "clean", "9999:1")[0]
    landing = _first(clean, "landing")
    assert landing is not None
    start_s = round(landing["t_vehicle_s"] + 1.0, 1)
    companion, _mock, out = _fly(tmp_path / "lost", f"{start_s}:60")
    lost = _lost_at(companion)
    assert start_s < lost <= start_s + HEARTBEAT_TIMEOUT_S + 2 * TICK_S
    unconfirmed = _first(companion, "landing_unconfirmed")
    assert unconfirmed is not None and "HEARTBEAT was lost" in unconfirmed["detail"]
    assert unconfirmed["t_vehicle_s"] - lost <= LINK_LOST_WINDOW_S + 2 * TICK_S
    assert out["e2e"]["completed"] is True
