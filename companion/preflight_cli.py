"""``tuav preflight``: every check the companion runs before it arms, without arming; one line each.

PASS, WARN or FAIL, and why; exit 0 when nothing fails, 1 when a check fails, 2 for a bad argument.
The checks: the mission, the policy against it, signing, the autopilot's HEARTBEAT, every rUAV's
telemetry, then the pre-arm checks of companion.preflight (readiness, the EKF origin, the speed and
acceleration limits, the failsafe settings, the fence, uploaded and read back). A fence uploaded
here is put back as the mission's ``fence.after_flight`` says before the command exits.
"""

from __future__ import annotations

import argparse
import sys
import tempfile

from companion import autopilot as ap
from companion.core.errors import UserError
from companion.preflight import FAIL, PASS, WARN, Check, after_flight


def add_arguments(p: argparse.ArgumentParser) -> None:
    from companion.cli import DEFAULT_AUTOPILOT
    from companion.signing import add_signing_argument

    p.add_argument("--policy", required=True, metavar="P", help="policy file (.npz) trained for the mission")
    p.add_argument("--mission", required=True, metavar="M", help="mission config YAML")
    p.add_argument("--autopilot", default=DEFAULT_AUTOPILOT, metavar="URL", help="autopilot link, as tuav companion")
    p.add_argument("--baud", type=int, default=None, help="serial baud rate")
    p.add_argument("--ruav-link", default=None, metavar="URL", help="rUAV link (default: the autopilot link)")
    add_signing_argument(p)
    p.add_argument("--sysid", type=int, default=191, help="the companion's MAVLink system id (default 191)")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="wall seconds to wait for the autopilot's HEARTBEAT (default 30)")
    p.add_argument("--ruav-wait", type=float, default=30.0, metavar="S",
                   help="wall seconds to wait for every rUAV's first BATTERY_STATUS (default 30)")
    p.add_argument("--lockstep", action="store_true", help="answer a simulated vehicle's TIMESYNC ticks")


def _offline_checks(args, say) -> tuple[object, object, bytes | None] | None:
    """Mission, policy, signing key: their checks; (mission, policy, key), or None once one failed."""
    from companion.core.mission import load_mission
    from companion.core.policy_file import load_policy
    from companion.signing import load_signing_key

    try:
        mission = load_mission(args.mission)
    except UserError as e:
        say(Check("mission checks", FAIL, str(e)))
        return None
    if not mission.is_paper_shaped:
        say(Check("mission checks", FAIL, f"{mission.source}: a fleet mission; the companion flies one charger"))
        return None
    say(Check("mission checks", PASS, f"{mission.source}: {mission.name}"))
    try:
        policy = load_policy(args.policy, mission)
    except UserError as e:
        say(Check("policy against mission", FAIL, str(e)))
        return None
    say(Check("policy against mission", PASS, f"{args.policy} is for {mission.name}"))
    try:
        key = load_signing_key(args.signing_key_file)
    except UserError as e:
        say(Check("signing", FAIL, str(e)))
        return None
    return mission, policy, key


def run(args) -> int:
    from companion.controller import Controller, Options
    from companion.flight_log import FlightLog
    from companion.link import open_link

    checks: list[Check] = []

    def say(check: Check) -> None:
        checks.append(check)
        print(check.line(), flush=True)

    got = _offline_checks(args, say)
    if got is None:
        return 1
    mission, policy, key = got
    if args.sysid in mission.deployment.ruav_system_ids or not 1 <= args.sysid <= 255:
        raise UserError(f"--sysid {args.sysid}: expected 1..255 and none of deployment.ruav_system_ids")
    opts = Options(sysid=args.sysid, connect_timeout_s=args.connect_timeout, ruav_wait_s=args.ruav_wait,
                   lockstep=args.lockstep)
    ap_link = open_link(args.autopilot, "autopilot", opts.sysid, opts.compid, args.baud, key)
    ruav_link = open_link(args.ruav_link, "rUAV", opts.sysid, opts.compid, args.baud, key) if args.ruav_link else None
    with tempfile.TemporaryDirectory(prefix="tuav-preflight-") as tmp:
        log = FlightLog(f"{tmp}/log")
        ctl = Controller(mission, policy, ap_link, ruav_link, log, opts)
        p = ctl.pilot
        try:
            say(Check("signing", PASS if key is not None else WARN,
                      "MAVLink 2 signing on both links" if key is not None
                      else "unsigned: anyone on the link could command the vehicle (--signing-key-file)"))
            try:
                ctl.connect()
            except UserError as e:
                say(Check("rUAV telemetry" if "BATTERY_STATUS" in str(e) else "autopilot link", FAIL, str(e)))
                return 1
            say(Check("autopilot link", PASS, f"{p.v.flavour} system {p.v.sysid} on {p.link.url}"))
            say(Check("rUAV telemetry", PASS, f"every rUAV reported: {sorted(ctl.ruav_ids)}"))
            try:
                pre = p.check_before_arming(say)
            except ap.FlightError as e:
                say(Check("pre-arm checks", FAIL, str(e)))
                return 1
            if pre.fence_installed:
                say(after_flight(p, pre))
        finally:
            ctl.leave_lockstep()
            log.close()
            ap_link.close()
            if ruav_link is not None:
                ruav_link.close()
    failed = [c.name for c in checks if c.status == FAIL]
    print(f"preflight: {'FAIL (' + ', '.join(failed) + ')' if failed else 'PASS'}", flush=True)
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="tuav preflight", description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except UserError as e:
        print(f"tuav preflight: error: {e}", file=sys.stderr)
        return UserError.exit_code
