"""``tuav plot-flight`` and the picture ``tuav demo`` writes: the series it draws come from the flight's
logs, the PNG is written, and bad input is one error line naming the file."""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.core.errors import UserError
from companion.core.mission import load_mission
from sim import cli
from sim.e2e import flight_picture as fp

ROOT = Path(__file__).resolve().parents[1]
MISSION = ROOT / "mission_configs" / "scenario-2.yaml"  # its policy moves: a track with hops
BATTERIES = "22.5,21.5,23.0"  # a little above the 20 Wh reserve: an episode of a few minutes
AUTOPILOT_SYSID = 1


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """One short lockstep mock flight: (its log directory, the demo's --json object, its stderr)."""
    log_dir = tmp_path_factory.mktemp("picture") / "demo"
    r = subprocess.run([sys.executable, "-m", "sim.cli", "demo", "--json", "--mission", str(MISSION),
                        "--batteries", BATTERIES, "--log-dir", str(log_dir)],
                       cwd=ROOT, capture_output=True, text=True, timeout=240, check=False)
    assert r.returncode == 0, r.stderr[-2000:]
    return log_dir, json.loads(r.stdout.strip().splitlines()[-1]), r.stderr


def local_positions_in(tlog: Path) -> list[tuple[float, float]]:
    """(x, y) of every LOCAL_POSITION_NED (id 32) the autopilot sent, by walking the .tlog's frames:
    not the reader under test."""
    from companion.mavlink import mavlink

    parser = mavlink.MAVLink(None)
    data, i, out = tlog.read_bytes(), 0, []
    while i + 8 < len(data):
        i += 8
        assert data[i] == 0xFD  # the companion writes MAVLink 2
        size = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        if data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16) == 32 and data[i + 5] == AUTOPILOT_SYSID:
            (m,) = parser.parse_buffer(data[i:i + size])
            out.append((m.x, m.y))
        i += size
    return out


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_demo_writes_the_picture_beside_its_logs_and_prints_its_path(flight):
    log_dir, out, stderr = flight
    assert out["run"]["picture"] == str(log_dir / fp.PICTURE_NAME)
    assert str(log_dir / fp.PICTURE_NAME) in stderr
    w, h = png_size(log_dir / fp.PICTURE_NAME)
    assert w >= 800 and h >= 400


def test_command_writes_a_png(flight, tmp_path, capsys):
    log_dir, _, _ = flight
    out = tmp_path / "sub" / "picture.png"
    assert cli.main(["plot-flight", str(log_dir), "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == str(out)
    w, h = png_size(out)
    assert w >= 800 and h >= 400
    assert out.stat().st_size > 20_000  # three panels with lines, not an empty canvas


def test_series_come_from_the_flight_log_and_tlog(flight):
    log_dir, out, _ = flight
    pic = fp.flight_data(log_dir)
    comp = log_dir / "companion"
    positions = local_positions_in(comp / "flight.tlog")
    (track,) = pic.chargers
    assert len(track.t_min) == len(positions) > 100
    np.testing.assert_array_equal(np.column_stack([track.north_m, track.east_m]), np.array(positions))

    recs = [json.loads(line) for line in (comp / "flight_log.jsonl").read_text().splitlines()]
    decisions = [r for r in recs if r["type"] == "decision"]
    mission = load_mission(MISSION)
    reserve = mission.battery.reserve_wh
    for i, sysid in enumerate(mission.deployment.ruav_system_ids):
        series = pic.batteries[f"rUAV {sysid}"]
        reported = [d["batteries_wh"][i] for d in decisions if d["live"][i]]
        assert list(series.values) == [*reported, reserve]  # every live report, then the crossing
        left_s = next(r["left_s"] for r in recs if r["type"] == "ruav_left_time" and r["sysid"] == sysid)
        assert series.t_min[-1] * 60.0 == pytest.approx(left_s)

    assert pic.harvest.values[0] == 0.0
    assert pic.harvest.values[-1] == pytest.approx(out["e2e"]["harvested_wh"], abs=1e-5)
    assert pic.harvest.values[-1] > 0.05  # the charger did harvest: the comparison is not 0 against 0
    # the model from the very same initial conditions as the demo's own comparison
    assert pic.model_harvest.values[-1] == pytest.approx(out["sim"]["harvested_wh"], rel=1e-9)
    assert np.all(np.diff(pic.model_harvest.values) >= 0.0)
    ft = [pic.model_batteries[f"rUAV {s}"].t_min[-1] for s in mission.deployment.ruav_system_ids]
    assert ft == pytest.approx(out["sim"]["flying_time_min"], rel=1e-9)


def test_a_fleet_draws_with_the_same_code(tmp_path):
    mission = load_mission(MISSION)
    t = np.linspace(0.0, 3.0, 50)
    chargers = [fp.Track("charger A", t, 5.0 + 20.0 * t / 3.0, np.full_like(t, 5.0)),
                fp.Track("charger B", t, np.full_like(t, 25.0), 25.0 - 20.0 * t / 3.0)]
    ruavs = {"rUAV 11": 0, "rUAV 12": fp.Track("rUAV 12", t, 15.0 + np.sin(t), 15.0 + np.cos(t))}
    line = fp.Series(t, 22.0 - t / 2.0)
    pic = fp.FlightPicture(title="fleet", mission=mission, chargers=chargers, ruavs=ruavs,
                           batteries={"rUAV 11": line, "rUAV 12": line}, harvest=fp.Series(t, t / 10.0))
    dwell = fp.dwell_fraction(mission, chargers)
    assert dwell.sum() == pytest.approx(1.0) and np.count_nonzero(dwell) >= 4
    w, h = png_size(fp.draw(pic, tmp_path / "fleet.png"))
    assert w >= 800 and h >= 400


def _error_line(argv, capsys) -> str:
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    return err


def test_missing_directory_or_files(tmp_path, capsys):
    assert str(tmp_path / "nope") in _error_line(["plot-flight", str(tmp_path / "nope")], capsys)
    assert "flight_log.jsonl" in _error_line(["plot-flight", str(tmp_path)], capsys)


def test_corrupt_logs_name_the_file(flight, tmp_path, capsys):
    log_dir, _, _ = flight
    bad = tmp_path / "companion"
    shutil.copytree(log_dir / "companion", bad)
    (bad / "flight.tlog").unlink()
    assert str(bad / "flight.tlog") in _error_line(["plot-flight", str(bad)], capsys)

    (bad / "flight.tlog").write_bytes(b"\x00" * 8 + b"not a mavlink frame at all" * 10)
    assert str(bad / "flight.tlog") in _error_line(["plot-flight", str(bad)], capsys)

    lines = (log_dir / "companion" / "flight_log.jsonl").read_text().splitlines()
    (bad / "flight_log.jsonl").write_text("\n".join([*lines[:5], '{"type": "decision", "k": 3', *lines[5:]]) + "\n")
    err = _error_line(["plot-flight", str(bad)], capsys)
    assert str(bad / "flight_log.jsonl") in err and "line 6" in err

    (bad / "flight_log.jsonl").write_text("\n".join(r for r in lines if "episode_start" not in r) + "\n")
    with pytest.raises(UserError, match="episode_start"):
        fp.flight_data(bad)
