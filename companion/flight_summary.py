"""The companion's summary of a flight (``summary.json``, ``--json``): flying times, energy, latency,
setpoint rate, links, events."""

from __future__ import annotations


def summarize(ctl) -> dict:
    """The summary of the flight ``ctl`` (a companion.controller.Controller) has flown so far."""
    p = ctl.pilot
    m = ctl.m
    pc, reserve = m.battery.consumption_w, m.battery.reserve_wh
    times, sources, harvested, harvested_ok = [], [], 0.0, True
    for r in ctl.ruavs.ruavs:
        if ctl.t0_v is None:
            t, src = None, "no episode"
        elif r.left_s is not None:
            t, src = r.left_s, "LEFT_S"
        elif r.gone_v is not None:
            t, src = r.gone_v - ctl.t0_v, "gone report"
        elif r.stale and r.last_report_v is not None:
            t, src = max(0.0, r.last_report_v - ctl.t0_v), "last report (silent)"
        else:
            t, src = None, "still flying"
        times.append(None if t is None else round(t / 60.0, 4))
        sources.append(src)
        if t is None or r.initial_wh is None:
            harvested_ok = False
        else:
            # energy balance: B_leave = B0 + H - Pc*t, B_leave = reserve at the crossing
            harvested += reserve - r.initial_wh + pc * t / 3600.0
    lat = sorted(ctl.latencies_us)

    def pct(q):
        return None if not lat else round(lat[min(len(lat) - 1, int(q * (len(lat) - 1) + 0.5))], 1)
    s = p.stats
    sp_rate_v = sp_rate_wall = None
    if s.first_v is not None and s.mission > 1:
        dv = s.last_v - s.first_v
        dw = s.last_wall - s.first_wall
        sp_rate_v = round((s.mission - 1) / dv, 2) if dv > 0 else None
        sp_rate_wall = round((s.mission - 1) / dw, 2) if dw > 0 else None
    links = {"autopilot": {"url": p.link.url} | vars(p.link.counters)
             | {"signing": p.link.signing()}}
    if ctl.ruav_link is not None:
        links["ruav"] = ({"url": ctl.ruav_link.url} | vars(ctl.ruav_link.counters)
                         | {"signing": ctl.ruav_link.signing()})
    return {
        "mission": m.name, "flavour": p.v.flavour, "completed": ctl.completed,
        "failure": ctl.failure, "pilot_override": p.control.taken_over,
        "flying_time_min": times, "flying_time_source": sources,
        "harvested_wh": round(harvested, 4) if harvested_ok else None,
        "initial_batteries_wh": [None if r.initial_wh is None else round(r.initial_wh, 3)
                                 for r in ctl.ruavs.ruavs],
        "ruav_system_ids": list(m.deployment.ruav_system_ids),
        "start_cell": ctl.start_cell, "t0_vehicle_s": ctl.t0_v, "decisions": ctl.decisions,
        "decision_latency_us": {"p50": pct(0.5), "p99": pct(0.99), "max": lat[-1] if lat else None, "n": len(lat)},
        "setpoints_sent": s.sent, "setpoints_sent_mission": s.mission,
        "max_setpoint_gap_vehicle_s": round(s.max_gap_v, 3),
        "setpoint_rate_hz_vehicle": sp_rate_v, "setpoint_rate_hz_wall": sp_rate_wall,
        "vehicle_s_per_wall_s": None if ctl.clock.rate() is None else round(ctl.clock.rate(), 3),
        "ignored": dict(ctl.ignored), "links": links,
        "event_counts": dict(ctl.event_counts), "events": list(ctl.log.events),
    }
