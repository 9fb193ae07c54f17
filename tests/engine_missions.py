"""Missions shared by the engine/training tests: the paper's scenarios and a 5 x 5 grid with 4 rUAVs."""

from __future__ import annotations

from pathlib import Path

import yaml

from companion.core.mission import load_mission, mission_from_dict

ROOT = Path(__file__).resolve().parents[1]


def big_mission():
    """5 x 5 grid, 4 rUAVs: nothing may assume 3 x 3 or three rUAVs."""
    d = yaml.safe_load((ROOT / "mission_configs" / "scenario-1.yaml").read_text())
    d["name"] = "grid-5x5-4"
    d["grid"]["rows"] = d["grid"]["cols"] = 5
    d["ruavs"] = [{"cell": [0, 0]}, {"cell": [4, 4]}, {"cell": [2, 1]}, {"cell": [1, 3]}]
    d["deployment"]["ruav_system_ids"] = [11, 12, 13, 14]
    return mission_from_dict(d, "<5x5 test>")


MISSIONS = {
    "scenario-1": lambda: load_mission(ROOT / "mission_configs" / "scenario-1.yaml"),
    "scenario-2": lambda: load_mission(ROOT / "mission_configs" / "scenario-2.yaml"),
    "grid-5x5-4": big_mission,
}
