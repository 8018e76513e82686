"""A flight as a pure function: ``fly_flight(campaign, i, j) -> row`` (flight i, controller j).

The row depends only on (campaign, i, j): the sampled parameters come from (seed, i), the truth's
seed too, and direct mode is deterministic, so the table is the same whatever the worker count or
finishing order. Only the timing columns (``*_wall_s``) and ``attempts`` (set by the driver) vary.

Per worker process, what does not depend on i is built once and kept: the missions and the compiled
kernels (warm-up, timed in ``warmup_wall_s`` of the first flight on that worker, and excluded from
``flight_wall_s``). Each flight's reference is a window computed as it flies (``_reference``).
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from offboard.campaign import metrics, truth
from offboard.campaign.spec import Campaign, flight_seed, flight_values, loss_rng

_CACHE: dict = {}
_WARM = {"done": False}
RESULT_COLUMNS = ("result", "success", "crashed", "crash_reason", "failsafe", "rmse_pos_m", "max_err_pos_m",
                  "rmse_true_pos_m", "max_tilt_deg", "ticks", "hover_ticks", "solver_failures",
                  "setpoints_lost", "states_lost", "flown_s", "mission_start_s", "est_thrust_scale",
                  "est_actuation_delay_s")
TIMING_COLUMNS = ("setup_wall_s", "flight_wall_s", "warmup_wall_s")


def columns(c: Campaign) -> list[str]:
    """flights.csv columns: identity, sampled parameters, results, attempts, timing (*_wall_s last)."""
    return (["flight", "controller", "seed", "mission"] + c.parameter_names + list(RESULT_COLUMNS)
            + ["attempts"] + list(TIMING_COLUMNS))


def _mission(c: Campaign, k: int):
    key = ("mission", c.digest, k)
    if key not in _CACHE:
        from offboard.mission import mission_from_text
        m = c.missions[k]
        _CACHE[key] = mission_from_text(m.text, m.path, c.vehicle)
    return _CACHE[key]


def _reference(c: Campaign, k: int, j: int, shift_paper_m=None):
    """Controller j's reference for mission k, translated by shift_paper_m (as Flight.__init__ builds it:
    a window of the T/20 table, computed as the flight goes; a new one per flight)."""
    from offboard.control.mpc import reference_rows, reference_tables, tabulate_for
    mission = _mission(c, k)
    ctrl = c.controllers[j].ctrl
    rows = None
    if reference_tables(ctrl) == "derivatives":  # the window's rows, computed once per mission
        key = ("rows", c.digest, k, j)
        if key not in _CACHE:
            _CACHE[key] = reference_rows(ctrl, mission.trajectory(), mission.duration_s, extra_knots=2)
        rows = _CACHE[key]
    return tabulate_for(c.vehicle, ctrl, mission.trajectory(), mission.duration_s, extra_knots=2,
                        shift_paper_m=shift_paper_m, rows_source=rows)


def _baseline_refs(c: Campaign, k: int, j: int):
    """(t, p, v, a) of mission k at the baseline's tick times (paper frame)."""
    key = ("base", c.digest, k, j)
    if key not in _CACHE:
        mission = _mission(c, k)
        P = 1.0 / c.controllers[j].rate_hz
        n = int(math.floor(mission.duration_s / P + 1e-9)) + 2
        t = P * np.arange(n)
        p, v, a = mission.trajectory().derivs(t)[:3]
        _CACHE[key] = (t, np.ascontiguousarray(p), np.ascontiguousarray(v), np.ascontiguousarray(a))
    return _CACHE[key]


def _shift_ned(c: Campaign, values: dict, mission) -> np.ndarray:
    """Translation (NED) of mission k so that the vehicle, at home, stands at the sampled offset
    from its start: shift = -(start + offset)."""
    n, e = truth.start_offset_ned_m(values)
    return np.array([-(mission.start_ned_m[0] + n), -(mission.start_ned_m[1] + e), 0.0]) \
        if (n or e) else np.zeros(3)


def _fence(mission, shift_ned):
    g = mission.geofence
    if not np.any(shift_ned):
        return g
    def mv(v, d):
        return None if v is None else v + d
    return dataclasses.replace(g, north_min_m=mv(g.north_min_m, shift_ned[0]), north_max_m=mv(g.north_max_m, shift_ned[0]),
                               east_min_m=mv(g.east_min_m, shift_ned[1]), east_max_m=mv(g.east_max_m, shift_ned[1]))


ACTUATOR_PX4_VERSION = "1.13.3"


def vehicle_px4_version(sim_cfg, spec) -> str | None:
    """The PX4 version a flight asks the vehicle to announce (AUTOPILOT_VERSION), or None for the
    sim file's own: the actuator interface (SET_ACTUATOR_CONTROL_TARGET) exists only before PX4
    v1.14, so its flights fly a vehicle announcing 1.13.3 (``sim-bridge --px4-version``) when the
    sim file's version is 1.14 or later; the daemon's preflight would refuse them otherwise."""
    from offboard.link.px4 import ignores_actuator_controls
    if spec.type == "ilqr_mpc" and spec.interface == "actuator" and ignores_actuator_controls(sim_cfg.px4_version_tuple):
        return ACTUATOR_PX4_VERSION
    return None


def truth_config(c: Campaign, i: int, values: dict | None = None):
    """Flight i's SimConfig (direct mode) and the overrides that produce it (wire mode's YAML keys)."""
    values = flight_values(c, i) if values is None else values
    ov = truth.sim_overrides({k: v for k, v in values.items() if k != "mission"}, c.sim)
    ov["physics.seed"] = flight_seed(c, i)
    return truth.apply_to_config(c.sim, ov), ov


def warm_up() -> float:
    """Once per process: compile / load every kernel; seconds spent (0 after the first call)."""
    if _WARM["done"]:
        return 0.0
    t0 = time.perf_counter()
    from offboard.campaign.direct import warm_up as warm_direct
    from offboard.control.mpc import MPC, ControllerConfig, reference_tables
    from offboard.control.reference import Helix, tabulate
    from offboard.model.params import VehicleParams
    warm_direct()
    p = VehicleParams.load()
    ctrl = ControllerConfig.load()
    for interface in ("actuator", "attitude_rate"):
        MPC(p, ctrl, tabulate(Helix(), p, ctrl.reference, 6.0, dt_s=0.005, tables=reference_tables(ctrl)),
            interface=interface).warm_up()
    _WARM["done"] = True
    return time.perf_counter() - t0


def _estimate_cells(estimates: dict) -> dict:
    """The disturbance estimator's final thrust scale and actuation delay (None, an empty cell:
    estimation off, the baseline, or a flight that never started)."""
    return {"est_thrust_scale": estimates.get("thrust_scale"),
            "est_actuation_delay_s": estimates.get("actuation_delay_s")}


def fly_flight(c: Campaign, i: int, j: int, fast: bool = True, record: bool = False, mode: str | None = None,
               run_dir=None, plots: bool = False) -> dict:
    """Fly flight i with controller j; returns the row (and, with ``record``, the trace as ``_trace``)."""
    warm_s = warm_up() if (mode or c.mode) == "direct" else 0.0
    if c.flight_delay_s > 0.0:
        time.sleep(c.flight_delay_s)  # testing only (docs/campaigns.md)
    t_setup = time.perf_counter()
    values = flight_values(c, i)
    spec = c.controllers[j]
    k = values["mission"]
    mission = _mission(c, k)
    sim_cfg, overrides = truth_config(c, i, values)
    shift_ned = _shift_ned(c, values, mission)
    fence = _fence(mission, shift_ned)
    px4_version = vehicle_px4_version(sim_cfg, spec)
    loss = float(values.get("packet_loss", 0.0))
    row = {"flight": i, "controller": spec.name, "seed": flight_seed(c, i), "mission": mission.name}
    for name in c.parameter_names:
        row[name] = values[name]
    mode = mode or c.mode
    if mode == "direct":
        from offboard.campaign.direct import fly_direct
        from offboard.control.mpc import MPC
        ref = None
        brefs = None
        shift_paper = np.array([shift_ned[0], -shift_ned[1], 0.0])
        if spec.type == "ilqr_mpc":
            ref = _reference(c, k, j, shift_paper)
        else:
            t, p, v, a = _baseline_refs(c, k, j)
            brefs = (t, p + shift_paper, v, a)
        if px4_version is not None:
            sim_cfg = dataclasses.replace(sim_cfg, px4_version=px4_version)
        setup_s = time.perf_counter() - t_setup
        t_fly = time.perf_counter()
        out = fly_direct(sim_cfg, spec, c.vehicle, c.daemon, ref, mission.duration_s, fence, baseline_refs=brefs,
                         loss=loss, loss_rng=loss_rng(c, i), fast=fast,
                         mpc_factory=lambda r: MPC(c.vehicle, spec.ctrl, r, interface=spec.interface),
                         start_ned_m=np.asarray(mission.start_ned_m, dtype=float) + shift_ned)
        fly_s = time.perf_counter() - t_fly
        tr = out.trace.arrays()
        fig = metrics.judge(tr["t_m"], tr["x"], tr["xr"], c.success, tr["x_true"], out.trace.bad_state)
        row.update(result=out.result, failsafe=out.failsafe, ticks=len(tr["t_m"]), hover_ticks=out.counts["hover"],
                   solver_failures=out.counts["solver_failures"], setpoints_lost=out.counts["setpoints_lost"],
                   states_lost=out.counts["states_lost"], flown_s=round(out.flown_s, 6),
                   mission_start_s=round(out.counts.get("mission_start_s", math.nan), 6))
        row.update(fig)
        row.update(_estimate_cells(out.estimates))
        if record:
            row["_trace"] = tr
            row["_events"] = out.events
            row["_estimates"] = out.estimates
    else:
        from offboard.campaign.wire import fly_wire
        setup_s = time.perf_counter() - t_setup
        t_fly = time.perf_counter()
        out = fly_wire(c, i, j, values, overrides, mission, shift_ned, fence, loss, run_dir=run_dir, plots=plots,
                       px4_version=px4_version)
        fly_s = time.perf_counter() - t_fly
        tr = out["trace"]
        fig = metrics.judge(tr["t_m"], tr["x"], tr["xr"], c.success, None, out.get("bad_state", False))
        row.update(result=out["result"], failsafe=out["failsafe"], ticks=len(tr["t_m"]), hover_ticks=out["hover"],
                   solver_failures=out["solver_failures"], setpoints_lost=out["setpoints_lost"],
                   states_lost=out["states_lost"], flown_s=round(out["flown_s"], 6),
                   mission_start_s=round(out["mission_start_s"], 6))
        row.update(fig)
        row.update(_estimate_cells(out["summary"].get("estimates", {})))
        row["run_dir"] = out.get("run_dir", "")
        if record:
            row["_trace"] = tr
    row["success"] = metrics.success(row, c.success)
    row["attempts"] = 1
    row["setup_wall_s"] = round(setup_s, 6)
    row["flight_wall_s"] = round(fly_s, 6)
    row["warmup_wall_s"] = round(warm_s, 6)
    return row


__all__ = ["fly_flight", "columns", "truth_config", "vehicle_px4_version", "warm_up", "RESULT_COLUMNS",
           "TIMING_COLUMNS", "ACTUATOR_PX4_VERSION"]
