"""What a lockstep flight did, in a form two flights can be compared by: its decisions, its setpoints
and its flying times (the recorded fixtures of tests/fixtures/flights/ and test_flight_fixtures.py).

The setpoints are every SET_POSITION_TARGET_LOCAL_NED the companion sent (from its .tlog): vehicle
time (``time_boot_ms``), position and type mask. They are kept run-length encoded (consecutive
setpoints to the same position form one run: first and last time, count) and as a SHA-256 over
every setpoint's exact values, so the file stays small and a difference in any one setpoint shows.
The run list says where two flights part; the digest says whether they part at all.
"""

from __future__ import annotations

import hashlib
import json
import struct
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures" / "flights"
SCENARIOS = ("scenario-1", "scenario-2", "scenario-3")
FLAVOURS = ("px4", "ardupilot")
SEEDS = (0, 1)
SHORT_INIT_RANGE_WH = [22.0, 28.0]  # episodes of a few minutes (as tests/test_e2e_accuracy.py flies)
COMPANION_SYSID = 191


def short_mission(out_dir: Path, name: str) -> Path:
    data = yaml.safe_load((ROOT / "mission_configs" / f"{name}.yaml").read_text())
    data["battery"]["init_range_wh"] = SHORT_INIT_RANGE_WH
    p = out_dir / f"{name}-short.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def fly(out_dir: Path, scenario: str, flavour: str, seed: int, timeout_s: float = 240.0) -> Path:
    """One lockstep ``tuav demo`` of the short scenario; returns its log directory."""
    mission = short_mission(out_dir, scenario)
    log_dir = out_dir / f"{scenario}-{flavour}-{seed}"
    cmd = [sys.executable, "-m", "sim.cli", "demo", "--json", "--mission", str(mission), "--flavour", flavour,
           "--seed", str(seed), "--log-dir", str(log_dir)]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout_s, check=False)
    if r.returncode != 0:
        raise RuntimeError(f"demo failed ({r.returncode}): {r.stderr[-2000:]}")
    return log_dir


def companion_dir(log_dir: Path) -> Path:
    hits = sorted(p.parent for p in log_dir.rglob("flight_log.jsonl"))
    if len(hits) != 1:
        raise RuntimeError(f"{log_dir}: expected one companion flight log, found {len(hits)}")
    return hits[0]


def setpoints(tlog: Path) -> list[tuple[int, float, float, float, int]]:
    """Every SET_POSITION_TARGET_LOCAL_NED the companion sent: (time_boot_ms, x, y, z, type_mask)."""
    from companion.mavlink import mavlink

    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    out = []
    data = tlog.read_bytes()
    i = 0
    while i + 8 < len(data):
        i += 8  # the tlog's timestamp, then one frame
        stx, n = data[i], data[i + 1]
        size = (12 + n + (13 if data[i + 2] & 1 else 0)) if stx == 0xFD else 8 + n
        msgs = parser.parse_buffer(data[i:i + size]) or []
        i += size
        for msg in msgs:
            if msg.get_type() == "SET_POSITION_TARGET_LOCAL_NED" and msg.get_srcSystem() == COMPANION_SYSID:
                out.append((int(msg.time_boot_ms), float(msg.x), float(msg.y), float(msg.z), int(msg.type_mask)))
    return out


def record(log_dir: Path) -> dict:
    """The comparable record of one flight."""
    cdir = companion_dir(log_dir)
    decisions = []
    for line in (cdir / "flight_log.jsonl").read_text().splitlines():
        rec = json.loads(line)
        if rec.get("type") == "decision":
            decisions.append({k: rec[k] for k in ("k", "t_vehicle_s", "cell", "levels", "action", "target_cell",
                                                  "setpoint_ned", "sent")})
    summary = json.loads((cdir / "summary.json").read_text())
    sps = setpoints(next(cdir.glob("*.tlog")))
    h = hashlib.sha256()
    runs: list[list] = []
    for t, x, y, z, mask in sps:
        h.update(struct.pack("<Iddd", t, x, y, z) + struct.pack("<H", mask))
        pos = [round(x, 4), round(y, 4), round(z, 4)]
        if runs and runs[-1][3] == pos and runs[-1][4] == mask:
            runs[-1][1] = t
            runs[-1][2] += 1
        else:
            runs.append([t, t, 1, pos, mask])
    return {
        "decisions": decisions,
        "setpoint_count": len(sps),
        "setpoint_sha256": h.hexdigest(),
        "setpoint_runs": runs,  # [first ms, last ms, count, position, type mask]
        "flying_time_min": summary["flying_time_min"],
        "harvested_wh": summary["harvested_wh"],
        "initial_batteries_wh": summary["initial_batteries_wh"],
        "start_cell": summary["start_cell"],
        "completed": summary["completed"],
    }


def fixture_path(scenario: str, flavour: str, seed: int) -> Path:
    return FIXTURES / f"{scenario}-{flavour}-seed{seed}.json"


def main() -> None:
    """Record every fixture: ``python tests/flight_record.py OUT_TMP_DIR``."""
    import tempfile

    FIXTURES.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        for scenario in SCENARIOS:
            for flavour in FLAVOURS:
                for seed in SEEDS:
                    rec = record(fly(Path(tmp), scenario, flavour, seed))
                    fixture_path(scenario, flavour, seed).write_text(json.dumps(rec, indent=1) + "\n")
                    print(scenario, flavour, seed, len(rec["decisions"]), rec["setpoint_count"], flush=True)


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    main()
