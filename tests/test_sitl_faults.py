"""Fault runs through the fault proxy on the real autopilots (sim/e2e/sitl_fault_runs.py; ``make faults``
runs all three runs on both, with longer episodes):

* ArduCopter SITL, 10 % loss + 50 ms both ways: completes, flying times within 0.25 min of
  ``tuav simulate``, the proxy dropped 7-13 % of the frames each way;
* PX4 SIH at 4x, a blackout of 3 s of wall time mid-episode (12 vehicle s; COM_OF_LOSS_T 1 s,
  COM_OBL_RC_ACT 5): the companion's heartbeat failsafe within 1.5 s of wall time (it counts a silent
  link in wall time, as at 1x: sim/e2e/sitl_fault_runs.py), PX4 falls back to Hold, the companion re-enters OFFBOARD and
  the mission completes, flying times as above.
"""

from __future__ import annotations

import pytest

from sim.e2e import sitl_fault_runs as runs
from tests.sitl_support import require_sitl

# flying times ~1.0, 0.6, 1.2 min: short, so that both runs together stay well under two minutes
BATTERIES_WH = (20.8, 20.5, 21.0)
# 4x: the blackout (3 s of wall time: 12 vehicle s) ends well inside these short episodes
PX4_SPEEDUP = 4.0
# The blackout 50 vehicle s after PX4 is ready (~28 s into the episode, which ends after ~72 s): its
# 12 s, the 2 s of stable link and the re-entry end ~30 s before the last rUAV leaves. (make faults'
# 80 s lies in its longer episodes; here it put the re-entry at the episode's very end, and a CI run
# ended the episode 1 s before it: "resumed at -".)
PX4_BLACKOUT_AFTER_READY_S = 50.0


@pytest.mark.sitl
def test_loss_and_latency_through_the_proxy_on_arducopter(tmp_path):
    require_sitl("ardupilot")
    row = runs.loss_run("ardupilot", tmp_path, batteries_wh=BATTERIES_WH)
    assert row["ok"], row["detail"]
    faults = row["out"]["run"]["proxy_stats"]["faults"]
    assert faults["dropped_out"] > 0 and faults["dropped_in"] > 0 and faults["delayed"] > 0


@pytest.mark.sitl
def test_blackout_through_the_proxy_on_px4_falls_back_to_hold_and_resumes(tmp_path):
    require_sitl("px4")
    row = runs.blackout_run("px4", tmp_path, speedup=PX4_SPEEDUP, batteries_wh=BATTERIES_WH,
                            after_ready_s=PX4_BLACKOUT_AFTER_READY_S)
    assert row["ok"], row["detail"]
    kinds = [(e.get("source"), e.get("event")) for e in row["out"]["e2e"]["events"]]
    assert ("proxy", "fault_blackout_start") in kinds and ("proxy", "fault_blackout_end") in kinds
    assert ("companion", "failsafe_resume_wait") in kinds  # it saw Hold (AUTO.LOITER) and waited for a stable link
