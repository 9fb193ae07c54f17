"""``tuav mock-vehicle``: a lightweight MAVLink 2 multicopter (sim/standins/mock_vehicle/)."""

from __future__ import annotations

import argparse
import math
import signal

from companion.core.errors import UserError
from companion.signing import add_signing_argument, load_signing_key

DEFAULT_LINK = "udpout:127.0.0.1:14540"  # PX4 SITL's onboard (offboard API) link
DEFAULT_LOSS_WALL_FLOOR_S = 0.2


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--link", action="append", default=None, metavar="URL",
                   help="a MAVLink port, any pymavlink URL (udpout:/udpin:/tcpin:/tcp:HOST:PORT, /dev/ttyX,BAUD); "
                        f"repeat for several ports; every message goes out on all. Default {DEFAULT_LINK}")
    p.add_argument("--flavour", choices=("px4", "ardupilot"), default="px4", help="which autopilot to imitate")
    p.add_argument("--speedup", type=float, default=1.0, help="vehicle time / wall time, as in SITL (tested up to 100)")
    p.add_argument("--mission", default=None, metavar="YAML",
                   help="take the speed/acceleration limits from this mission's deployment section")
    p.add_argument("--home-ned", default=None, metavar="N,E",
                   help="where the vehicle stands before takeoff, in local NED metres (default 0,0)")
    p.add_argument("--sysid", type=int, default=1, help="MAVLink system id (default 1)")
    p.add_argument("--faults", default=None, metavar="SPEC",
                   help="fault injection, e.g. loss=0.1,latency_ms=50,blackout=600:3,override=1200,nak=arm "
                        "(see docs/mock-vehicle.md)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fault injection's random draws")
    p.add_argument("--events", default=None, metavar="FILE",
                   help="append JSON-lines events (mode changes, faults, bad input) here instead of stderr")
    p.add_argument("--max-vehicle-s", type=float, default=None, help="stop after this much vehicle time")
    p.add_argument("--loss-wall-floor-s", type=float, default=DEFAULT_LOSS_WALL_FLOOR_S, metavar="S",
                   help="wall-clock floor of the vehicle-time rules: PX4 offboard loss (COM_OF_LOSS_T) also waits S "
                        "wall seconds since the last setpoint, a pre-stream gap S/2, the preflight auto-disarm 10 S, "
                        "so scheduling hiccups at high speed-ups are no loss (default "
                        f"{DEFAULT_LOSS_WALL_FLOOR_S}; 0: pure vehicle time; no effect at speed-up <= 5)")
    p.add_argument("--lockstep", default=None, metavar="I,J,...",
                   help="lockstep: vehicle time advances by --lockstep-step-s only when the peers on these links "
                        "(indices of --link, asked in this order each tick) have answered the tick's TIMESYNC; "
                        "--speedup is then unused (as fast as the peers go)")
    p.add_argument("--lockstep-step-s", type=float, default=0.05, metavar="S",
                   help="vehicle seconds per lockstep tick (default 0.05)")
    add_signing_argument(p)


def parse_lockstep(text: str | None, n_links: int) -> tuple[int, ...] | None:
    if text is None:
        return None
    try:
        order = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise UserError(f"--lockstep: expected link indices separated by commas, got {text!r}") from None
    if not order or len(set(order)) != len(order) or not all(0 <= i < n_links for i in order):
        raise UserError(f"--lockstep {text}: expected distinct indices of the {n_links} --link(s), 0..{n_links - 1}")
    return order


def parse_home(text: str | None) -> tuple[float, float]:
    if text is None:
        return (0.0, 0.0)
    parts = text.split(",")
    try:
        n, e = (float(x) for x in parts)
    except ValueError:
        raise UserError(f"--home-ned: expected N,E in metres (two numbers), got {text!r}") from None
    if not (math.isfinite(n) and math.isfinite(e)) or max(abs(n), abs(e)) > 100_000:
        raise UserError(f"--home-ned: expected finite N,E within 100 km of the origin, got {text!r}")
    return (n, e)


def build_config(args: argparse.Namespace):
    """Validate the arguments (UserError on anything wrong) and build the server config."""
    from companion.core.mission import load_mission
    from companion.link import check_url
    from sim.standins.faults import parse_faults
    from sim.standins.mock_vehicle import FLAVOURS, ServerConfig, VehicleConfig

    if not (math.isfinite(args.speedup) and 0 < args.speedup <= 1000):
        raise UserError(f"--speedup: expected a number in (0, 1000], got {args.speedup}")
    if not 1 <= args.sysid <= 255:
        raise UserError(f"--sysid: expected 1..255, got {args.sysid}")
    if args.max_vehicle_s is not None and not args.max_vehicle_s > 0:
        raise UserError(f"--max-vehicle-s: expected a positive number, got {args.max_vehicle_s}")
    if not (math.isfinite(args.loss_wall_floor_s) and 0 <= args.loss_wall_floor_s <= 10):
        raise UserError(f"--loss-wall-floor-s: expected 0..10 seconds, got {args.loss_wall_floor_s}")
    links = args.link or [DEFAULT_LINK]
    for url in links:
        check_url(url, f"--link {url!r}")
    speed = accel = None
    if args.mission is not None:
        dep = load_mission(args.mission).deployment
        speed, accel = dep.max_speed_m_s, dep.max_accel_m_s2
    vehicle = VehicleConfig(flavour=FLAVOURS[args.flavour], sysid=args.sysid, home_ned_m=parse_home(args.home_ned),
                            max_speed_m_s=speed, max_accel_m_s2=accel, loss_wall_floor_s=args.loss_wall_floor_s)
    if not (math.isfinite(args.lockstep_step_s) and 0.001 <= args.lockstep_step_s <= 1.0):
        raise UserError(f"--lockstep-step-s: expected 0.001..1 vehicle seconds, got {args.lockstep_step_s}")
    return ServerConfig(links=links, vehicle=vehicle, speedup=args.speedup, faults=parse_faults(args.faults),
                        seed=args.seed, signing_key=load_signing_key(args.signing_key_file),
                        lockstep=parse_lockstep(args.lockstep, len(links)), lockstep_step_s=args.lockstep_step_s)


def run(args: argparse.Namespace) -> int:
    from sim.standins.mock_vehicle import MockVehicleServer
    from sim.standins.mock_vehicle.events import EventLog

    cfg = build_config(args)
    try:
        events = EventLog(path=args.events, keep=False)
    except OSError as e:
        raise UserError(f"--events {args.events}: cannot open for appending: {e.strerror or e}") from None
    server = MockVehicleServer(cfg, events)
    server.open()  # UserError for a link that cannot be opened (port in use, no device)

    def _stop(signum, _frame):
        server.request_stop()

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        server.serve(max_vehicle_s=args.max_vehicle_s)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        events.close()
    return 0
