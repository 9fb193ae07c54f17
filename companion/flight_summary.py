"""The companion's summary of a flight (``summary.json``, ``--json``): flying times, energy, latency,
setpoint rate, links, events."""

from __future__ import annotations


class FlightSummaryMixin:
    def summary(self) -> dict:
        m = self.m
        pc, reserve = m.battery.consumption_w, m.battery.reserve_wh
        times, sources, harvested, harvested_ok = [], [], 0.0, True
        for r in self.ruavs.ruavs:
            if self.t0_v is None:
                t, src = None, "no episode"
            elif r.left_s is not None:
                t, src = r.left_s, "LEFT_S"
            elif r.gone_v is not None:
                t, src = r.gone_v - self.t0_v, "gone report"
            elif r.stale and r.last_report_v is not None:
                t, src = max(0.0, r.last_report_v - self.t0_v), "last report (silent)"
            else:
                t, src = None, "still flying"
            times.append(None if t is None else round(t / 60.0, 4))
            sources.append(src)
            if t is None or r.initial_wh is None:
                harvested_ok = False
            else:
                # energy balance: B_leave = B0 + H - Pc*t, B_leave = reserve at the crossing
                harvested += reserve - r.initial_wh + pc * t / 3600.0
        lat = sorted(self.latencies_us)

        def pct(q):
            return None if not lat else round(lat[min(len(lat) - 1, int(q * (len(lat) - 1) + 0.5))], 1)
        sp_rate_v = sp_rate_wall = None
        if self.sp_first_v is not None and self.mission_sp > 1:
            dv = self.sp_last_v - self.sp_first_v
            dw = self.sp_last_wall - self.sp_first_wall
            sp_rate_v = round((self.mission_sp - 1) / dv, 2) if dv > 0 else None
            sp_rate_wall = round((self.mission_sp - 1) / dw, 2) if dw > 0 else None
        links = {"autopilot": {"url": self.ap_link.url} | vars(self.ap_link.counters)
                 | {"signing": self.ap_link.signing()}}
        if self.ruav_link is not None:
            links["ruav"] = ({"url": self.ruav_link.url} | vars(self.ruav_link.counters)
                             | {"signing": self.ruav_link.signing()})
        return {
            "mission": m.name, "flavour": self.v.flavour, "completed": self.completed,
            "failure": self.failure, "pilot_override": self.control.taken_over,
            "flying_time_min": times, "flying_time_source": sources,
            "harvested_wh": round(harvested, 4) if harvested_ok else None,
            "initial_batteries_wh": [None if r.initial_wh is None else round(r.initial_wh, 3)
                                     for r in self.ruavs.ruavs],
            "ruav_system_ids": list(m.deployment.ruav_system_ids),
            "start_cell": self.start_cell, "t0_vehicle_s": self.t0_v, "decisions": self.decisions,
            "decision_latency_us": {"p50": pct(0.5), "p99": pct(0.99), "max": lat[-1] if lat else None, "n": len(lat)},
            "setpoints_sent": self.sp_sent, "setpoints_sent_mission": self.mission_sp,
            "max_setpoint_gap_vehicle_s": round(self.max_sp_gap_v, 3),
            "setpoint_rate_hz_vehicle": sp_rate_v, "setpoint_rate_hz_wall": sp_rate_wall,
            "vehicle_s_per_wall_s": None if self.clock.rate() is None else round(self.clock.rate(), 3),
            "ignored": dict(self.ignored), "links": links,
            "event_counts": dict(self._event_counts), "events": list(self.log.events),
        }
