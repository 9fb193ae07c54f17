"""The checks before arming, one line each: PASS, WARN or FAIL, and why.

The companion runs them in its PREPARE stage (companion.pilot) and refuses to arm on a FAIL; `tuav
preflight` (companion.preflight_cli) runs the same functions without arming and prints every line,
so the two cannot drift apart. One check is advisory in flight: the autopilot's failsafe settings
against the mission's (companion.failsafe_params). The companion reports them and flies, since a
site may want its RTL; preflight counts a contradiction as a FAIL, for the operator to decide
before the flight.

Each check goes through the pilot's public methods, so every wait is a loop of the companion's
``spin``: its HEARTBEAT and (in lockstep) the vehicle's ticks go on meanwhile.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from companion import autopilot as ap
from companion import ekf_origin, failsafe_params, fence_upload, speed_limits
from companion.core.grid import GlobalOrigin
from companion.readiness import wait_until_ready

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"
ADVISORY_IN_FLIGHT = ("failsafe parameters",)


@dataclass(frozen=True)
class Check:
    name: str
    status: str
    why: str

    def line(self) -> str:
        return f"{self.status:4}  {self.name}: {self.why}"


@dataclass
class PreArm:
    """What the pre-arm checks found: the EKF origin (where one was needed), the fence saved before
    the mission's went up (to put back after the flight), and every check."""

    origin: GlobalOrigin | None = None
    fence_saved: fence_upload.Saved | None = None
    fence_installed: bool = False
    checks: list[Check] | None = None


class LoopLink:
    """The pilot's link as the stand-alone exchanges (ekf_origin, fence_upload) see it: ``poll()``
    runs one pass of the companion's loop and returns the autopilot's messages of that pass."""

    def __init__(self, pilot):
        self.pilot = pilot

    def poll(self) -> list:
        return self.pilot.collect_during_spin()

    def send(self, msg) -> None:
        self.pilot.send(msg)


def origin_needed(mission) -> bool:
    """A geographic mission, or a fence to place, needs the EKF origin."""
    return mission.deployment.origin is not None or mission.fence is not None


def run_pre_arm(pilot, report: Callable[[Check], None], stop_on_fail: bool) -> PreArm:
    """Readiness, the EKF origin, the speed limits, the failsafe settings, the fence, in that order.
    ``report`` gets each check as it ends; with ``stop_on_fail`` a FAIL (not an advisory one) raises
    FlightError with its reason, before anything else is sent."""
    out = PreArm(checks=[])
    m, fl = pilot.m, pilot.v.flavour

    def done(check: Check) -> None:
        out.checks.append(check)
        report(check)
        if stop_on_fail and check.status == FAIL and check.name not in ADVISORY_IN_FLIGHT:
            raise ap.FlightError(check.why)

    def attempt(name: str, fn: Callable[[], Check]) -> None:
        try:
            done(fn())
        except ap.LinkLost:
            raise
        except ap.FlightError as e:
            done(Check(name, FAIL, str(e)))

    def readiness() -> Check:
        if pilot.v.armed:
            return Check("readiness", PASS, "already armed")
        took = wait_until_ready(pilot, pilot.opts.ready_timeout_s)
        return Check("readiness", PASS, f"ready to arm (waited {took:.1f} vehicle s)")

    def origin() -> Check:
        if not origin_needed(m):
            return Check("origin", PASS, "local mission (deployment.origin_ned_m), no fence: no EKF origin needed")
        got = ekf_origin.wait_for_origin(LoopLink(pilot), pilot.v.sysid, pilot.v.compid, clock=pilot.clock,
                                         wall=pilot.wall.now)
        if isinstance(got, str):
            return Check("origin", FAIL, got)
        out.origin = got
        return Check("origin", PASS, f"EKF origin {got.lat_deg:.7f}, {got.lon_deg:.7f}, {got.alt_m:.1f} m AMSL")

    def limits() -> Check:
        found = speed_limits.apply(pilot)
        return Check("speed and acceleration limits", PASS, ", ".join(f"{n} {v:g}" for n, v in found.items()))

    def failsafes() -> Check:
        differ = [f for f in failsafe_params.check(pilot) if f.differs]
        if not differ:
            return Check("failsafe parameters", PASS, "the autopilot's reactions to a lost companion are the mission's")
        return Check("failsafe parameters", FAIL, "; ".join(
            f"{f.param} = {'no value' if f.value is None else f'{f.value:g}'}: {f.reaction}"
            + (f" ({f.fix})" if f.fix else "") for f in differ))

    def fence() -> Check:
        if m.fence is None:
            return Check("fence", PASS, "no fence section: the companion's own setpoint clamp only")
        if out.origin is None:
            return Check("fence", FAIL, "the fence cannot be placed without the EKF origin")
        ex = fence_upload.LinkExchange(LoopLink(pilot), pilot.v.sysid, pilot.v.compid, wall=pilot.timer)
        res = fence_upload.install(ex, m, fl, ekf_origin=out.origin)
        out.fence_saved = res.saved
        out.fence_installed = res.ok
        return Check("fence", PASS if res.ok else FAIL, res.reason)

    attempt("readiness", readiness)
    attempt("origin", origin)
    attempt("speed and acceleration limits", limits)
    attempt("failsafe parameters", failsafes)
    attempt("fence", fence)
    return out


def after_flight(pilot, pre: PreArm) -> Check:
    """The mission's ``fence.after_flight`` (restore, remove, keep), once the vehicle is down."""
    if pilot.m.fence is None or not pre.fence_installed:
        return Check("fence after the flight", PASS, "no fence of ours on the autopilot")
    ex = fence_upload.LinkExchange(LoopLink(pilot), pilot.v.sysid, pilot.v.compid, wall=pilot.timer)
    res = fence_upload.after_flight(ex, pilot.m, pilot.v.flavour, pre.fence_saved)
    return Check("fence after the flight", PASS if res.ok else FAIL, res.reason)
