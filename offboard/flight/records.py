"""What a flight records: counters, one samples.csv row per tick, log-failure alerts, the summary."""
from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from offboard.model.params import NX


@dataclass
class FlightStats:
    ticks: int = 0
    setpoints_sent: int = 0
    overruns: int = 0
    solves: int = 0
    last_solve_ms: float = math.nan   # the percentiles come from the run's CSV at the end:
    last_latency_ms: float = math.nan  # nothing here grows with the length of a run
    clipped: int = 0
    solver_failures: int = 0
    late_dropped: int = 0          # setpoints not sent because the state aged past stale_state_s
    held_after_silence: int = 0    # ticks not sent after >= COM_OF_LOSS_T of silence, until a new HEARTBEAT
    commands_refused: int = 0      # MPC commands the encoder refused (out of range): the hover went out instead
    injected: dict = field(default_factory=lambda: {"non_finite": 0, "solver_failure": 0})
    events: list = field(default_factory=list)


class FlightRecorder:
    """samples.csv rows (``RunLog``) and the one alert per log when writing it fails (disk full, I/O
    error): control goes on, the failures are counted."""

    def __init__(self, runlog, link, reference, feed, event, time_s):
        self.runlog, self.link, self.reference, self.feed = runlog, link, reference, feed
        self.event = event
        self.time_s = time_s
        self._tlog_alerted = False
        self._csv_alerted = False

    def row(self, phase, t_m, action: str, x, u, r, latency_ms=None, compute_ms=None) -> None:
        xr = self.reference.state_at(t_m)  # a buffer the next call reuses: formatted below
        xs = x if x is not None else np.full(NX, np.nan)
        solved = r is not None and r.solve is not None
        self.runlog.row([f"{self.time_s():.6f}", f"{t_m:.6f}", phase, action, int(solved),
                         f"{r.solve.solve_time_s * 1e3:.4f}" if solved else "",
                         r.solve.status.name if solved else "",
                         "" if latency_ms is None else f"{latency_ms:.4f}",
                         "" if compute_ms is None else f"{compute_ms:.4f}",
                         f"{r.solve.max_violation:.6g}" if solved else ""]
                        + [f"{v:.9g}" for v in xs] + [f"{v:.9g}" for v in xr]
                        + [f"{v:.9g}" for v in (u if u is not None else np.full(4, np.nan))]
                        + [f"{v:.9g}" for v in (r.u_unclipped if r is not None else np.full(4, np.nan))]
                        + self.feed.csv_cells(), t_vehicle_us=self.link.tel.x_time_usec)

    def check_logs(self) -> None:
        tl = self.link.tlog
        if tl is not None and tl.errors and not self._tlog_alerted:
            self._tlog_alerted = True
            self.event(f"log write failed: tlog: {tl.last_error} (flight continues; counted in tlog_errors)",
                       logging.ERROR)
        if self.runlog.write_errors and not self._csv_alerted:
            self._csv_alerted = True
            self.event("log write failed: samples.csv (flight continues; counted in csv_errors)", logging.ERROR)


def delta(now: dict, before: dict) -> dict:
    return {k: v - before.get(k, 0) for k, v in now.items() if v - before.get(k, 0)}


def flight_summary(f) -> dict:
    """summary.json's fields for ``offboard.daemon.Flight`` ``f`` (before the run folder adds its own)."""
    st = f.stats
    s = {"mission": f.name, "result": f.result, "interface": f.cfg.interface,
         "rate_hz": f.cfg.rate_hz, "lockstep": f.cfg.lockstep, "reference": f.ctrl.reference,
         "duration_s": f.duration_s, "wall_s": round(f.wall_s, 3),
         "mission_wall_s": round(f.mission_wall_s, 3),
         "rss_mb_mission_start": f.rss_mb_start, "rss_mb_mission_end": f.rss_mb_end,
         "ticks": st.ticks, "setpoints_sent": st.setpoints_sent, "overruns": st.overruns,
         "tick_late_ms_max": None if f.cfg.lockstep else round(f.schedule.worst_late_s * 1e3, 3),
         "solves": st.solves, "solver_failures": st.solver_failures, "clipped_ticks": st.clipped,
         "late_dropped": st.late_dropped, "held_after_silence": st.held_after_silence,
         "commands_refused": st.commands_refused, "injected": dict(st.injected),
         "guard": dict(f.guard.counts), "guard_faults": dict(f.guard.faults),
         "link": delta(f.link.counts, f.link_counts0), "tx_by_type": delta(f.link.tx_by_type, f.tx0),
         "rx_by_type": delta(f.link.rx_by_type, f.rx0), "preflight": dict(f.preflight_result),
         "ekf_reset_offset": f.watch.offset_summary(),
         "events": st.events}
    s["estimates"] = f.estimates_summary()
    s["tracking"] = f.mpc.capture.summary()
    s["csv_errors"] = f.runlog.write_errors
    if f.link.tlog is not None:
        s["tlog_frames"] = f.link.tlog.frames
        s["tlog_errors"] = f.link.tlog.errors
    return s


def not_started_summary(name: str, result: str, cfg, ctrl, duration_s: float, wall_s: float, link_delta: dict,
                        event_t_s: float, csv_errors: int) -> dict:
    """The summary of a flight that could not be set up (the vehicle was never touched)."""
    return {"mission": name, "result": result, "interface": cfg.interface, "rate_hz": cfg.rate_hz,
            "lockstep": cfg.lockstep, "reference": ctrl.reference, "duration_s": float(duration_s),
            "wall_s": round(wall_s, 3), "mission_wall_s": 0.0, "ticks": 0, "setpoints_sent": 0,
            "overruns": 0, "tick_late_ms_max": None, "link": link_delta,
            "events": [{"t_s": round(event_t_s, 4), "text": result}], "csv_errors": csv_errors}
