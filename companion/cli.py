"""``tuav companion`` / ``tuav-companion``: fly a trained policy through a MAVLink autopilot.

Order of checks (nothing but HEARTBEATs reaches the vehicle before all pass): mission config,
policy file against that mission, signing key, log directory (never overwritten), links, the
autopilot's HEARTBEAT (a PX4 or ArduPilot vehicle), every rUAV's first BATTERY_STATUS.
Exit codes: 0 flown to the end (see ``completed`` in the summary), 1 flight failure (no ACK,
refused command, timeout), 2 user error, 130/143 interrupted by SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys

from companion.core.errors import UserError

DEFAULT_AUTOPILOT = "udpin:127.0.0.1:14540"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", required=True, metavar="P", help="policy file (.npz) trained for the mission")
    p.add_argument("--mission", required=True, metavar="M", help="mission config YAML")
    p.add_argument("--autopilot", default=DEFAULT_AUTOPILOT, metavar="URL",
                   help=f"autopilot link: udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, or a serial device "
                        f"DEV[,BAUD] (default {DEFAULT_AUTOPILOT}, PX4 SITL's onboard port)")
    p.add_argument("--baud", type=int, default=None, help="serial baud rate (default 57600, or DEV,BAUD)")
    p.add_argument("--ruav-link", default=None, metavar="URL",
                   help="link on which the rUAVs report (default: the autopilot link)")
    p.add_argument("--log", default=None, metavar="DIR",
                   help="flight log directory, new or empty (default ./flight-logs/<UTC time>/)")
    from companion.signing import add_signing_argument
    add_signing_argument(p)
    p.add_argument("--sysid", type=int, default=191, help="the companion's MAVLink system id (default 191)")
    p.add_argument("--setpoint-rate-hz", type=float, default=15.0,
                   help="setpoint stream rate in vehicle time (>= 10, default 15)")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="wall seconds to wait for the autopilot's HEARTBEAT (default 30)")
    p.add_argument("--ruav-wait", type=float, default=30.0, metavar="S",
                   help="wall seconds to wait for every rUAV's first BATTERY_STATUS (default 30)")
    p.add_argument("--lockstep", action="store_true",
                   help="answer the (simulated) vehicle's TIMESYNC ticks: vehicle time advances only when the "
                        "companion has handled each tick (tuav mock-vehicle --lockstep); the flight log is the "
                        "same byte for byte at any machine load")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress messages on stderr")


def _check_args(args, mission) -> None:
    if not 1 <= args.sysid <= 255:
        raise UserError(f"--sysid: expected 1..255, got {args.sysid}")
    if args.sysid in mission.deployment.ruav_system_ids:
        raise UserError(f"--sysid {args.sysid} is one of the rUAVs' ids (deployment.ruav_system_ids)")
    if not args.setpoint_rate_hz >= 10:
        raise UserError(f"--setpoint-rate-hz: expected >= 10 (vehicle time), got {args.setpoint_rate_hz}")
    if not (args.connect_timeout > 0 and args.ruav_wait > 0):
        raise UserError("--connect-timeout and --ruav-wait must be positive")


def _print_summary(s: dict, out) -> None:
    state = "completed" if s["completed"] else "NOT completed"
    print(f"tuav companion: mission {s['mission']} ({s['flavour']}): {state}"
          + (f" - {s['failure']}" if s.get("failure") else ""), file=out)
    for sysid, t, src in zip(s["ruav_system_ids"], s["flying_time_min"], s["flying_time_source"]):
        print(f"  rUAV {sysid}: " + ("-" if t is None else f"{t:7.2f} min") + f"  ({src})", file=out)
    known = [t for t in s["flying_time_min"] if t is not None]
    if known:
        print(f"  mean flying time {sum(known) / len(known):.2f} min", file=out)
    if s.get("harvested_wh") is not None:
        print(f"  harvested {s['harvested_wh']:.3f} Wh (total)", file=out)
    lat = s["decision_latency_us"]
    if lat["n"]:
        print(f"  {s['decisions']} decisions, latency p50 {lat['p50']} us, p99 {lat['p99']} us; setpoints "
              f"{s['setpoint_rate_hz_vehicle']} Hz vehicle / {s['setpoint_rate_hz_wall']} Hz wall", file=out)
    if s["events"]:
        kinds = sorted(s["event_counts"].items())
        print("  events: " + ", ".join(f"{k} x{n}" for k, n in kinds if not k.startswith("left_s_")), file=out)


def run(args) -> int:
    """``tuav companion``: prepare (every check, before any link opens), open the links, fly, finish."""
    mission, policy, opts, secret, log_dir = prepare(args)
    ap_link, ruav_link, log, tlog = open_links(args, opts, secret, log_dir)
    comp, summary, path, code, user_error = fly(args, mission, policy, opts, secret, ap_link, ruav_link, log, tlog)
    if user_error is not None:
        raise user_error
    return finish(args, comp, summary, path, code)


def prepare(args):
    """Mission, policy (against the mission), arguments, signing key, log directory: each refused
    with one clear line (UserError) before anything is sent."""
    from companion.controller import Options
    from companion.core.mission import load_mission
    from companion.core.policy_file import load_policy
    from companion.flight_log import check_log_dir
    from companion.signing import load_signing_key

    mission = load_mission(args.mission)
    if not mission.is_paper_shaped:  # fleets and moving rUAVs are offline only (docs/fleets.md)
        raise UserError(f"{mission.source}: the companion flies one charger over static rUAVs; this mission is a "
                        f"fleet mission (chargers: {mission.n_chargers}, moving rUAVs: "
                        f"{'no' if mission.ruavs_static else 'yes'}), flown offline only")
    policy = load_policy(args.policy, mission)  # refuses a policy for another mission
    _check_args(args, mission)
    secret = load_signing_key(args.signing_key_file)
    log_dir = check_log_dir(args.log)
    opts = Options(sysid=args.sysid, setpoint_rate_hz=args.setpoint_rate_hz, connect_timeout_s=args.connect_timeout,
                   ruav_wait_s=args.ruav_wait, lockstep=args.lockstep)
    return mission, policy, opts, secret, log_dir


def open_links(args, opts, secret, log_dir):
    """The autopilot link, the rUAV link (if separate), the flight log and the .tlog both links write."""
    from companion.flight_log import TLOG_NAME, FlightLog
    from companion.link import TlogWriter, open_link

    ap_link = open_link(args.autopilot, "autopilot", opts.sysid, opts.compid, args.baud, secret)
    ruav_link = None
    try:
        if args.ruav_link:
            ruav_link = open_link(args.ruav_link, "rUAV", opts.sysid, opts.compid, args.baud, secret)
        log = FlightLog(log_dir)
    except BaseException:
        ap_link.close()
        if ruav_link is not None:
            ruav_link.close()
        raise
    tlog = TlogWriter(log.dir / TLOG_NAME)
    ap_link.tlog = tlog
    if ruav_link is not None:
        ruav_link.tlog = tlog
    return ap_link, ruav_link, log, tlog


def fly(args, mission, policy, opts, secret, ap_link, ruav_link, log, tlog):
    """Run the companion (SIGINT/SIGTERM stop it cleanly); write the summary and close everything,
    whatever happened. Returns (companion, summary, its path, exit code, a UserError met in flight or None)."""
    from companion.autopilot import FlightError
    from companion.controller import Controller, Interrupted
    from companion.progress import printer

    say = printer("tuav companion: ", quiet=args.quiet)
    comp = Controller(mission, policy, ap_link, ruav_link, log, opts, say)
    # (the links' URLs are in the summary: the log of a lockstep flight is the same from run to run)
    log.record("start", mission=mission.name, policy=policy.path, signing=secret is not None, sysid=opts.sysid,
               lockstep=opts.lockstep)
    say(f"log: {log.dir}; signing {'on' if secret is not None else 'off'}")

    def on_signal(signum, _frame):
        comp.request_stop(signal.Signals(signum).name)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    code, user_error = 0, None
    try:
        comp.run()
    except Interrupted as e:
        comp.fail(f"interrupted by {e.signame}", "interrupted", signal=e.signame,
                  detail="stopped streaming and exited")
        code = 130 if e.signame == "SIGINT" else 143
    except FlightError as e:
        comp.fail(str(e), "flight_failure", detail=str(e))
        code = FlightError.exit_code
    except UserError as e:
        comp.fail(str(e), "user_error", detail=str(e))  # the CLI says it, in one line
        user_error = e
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        comp.leave_lockstep()
        summary = comp.summary()
        path = log.write_summary(summary)
        log.close()
        tlog.close()
        ap_link.close()
        if ruav_link is not None:
            ruav_link.close()
    return comp, summary, path, code, user_error


def finish(args, comp, summary: dict, path, code: int) -> int:
    """Print the summary (text, or --json on stdout) and say where it is; the exit code."""
    from companion.flight_log import json_safe

    if args.json:
        print(json.dumps(json_safe(summary), default=str))
    else:
        _print_summary(summary, sys.stdout)
    if not args.quiet:
        if args.json:
            _print_summary(summary, sys.stderr)
        print(f"tuav companion: summary: {path}", file=sys.stderr, flush=True)
    if code == 1:
        print(f"tuav companion: flight failure: {comp.failure}", file=sys.stderr)
    return code


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``tuav-companion`` console script (same options as ``tuav companion``)."""
    p = argparse.ArgumentParser(prog="tuav-companion", description="fly a trained policy through a MAVLink autopilot")
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return int(run(args) or 0)
    except UserError as e:
        print(f"tuav-companion: error: {e}", file=sys.stderr)
        return UserError.exit_code
    except KeyboardInterrupt:
        print("tuav-companion: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
