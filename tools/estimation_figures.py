"""Figures of docs/estimation.md: position RMSE (t >= 5 s) with and without estimation.

    python tools/estimation_figures.py wire [--missions helix.yaml lemniscate.yaml] [--json OUT]
    python tools/estimation_figures.py wire --sim-config config/sim_mismatch.yaml   # any sim YAML
    python tools/estimation_figures.py inprocess

``wire``: the daemon against sim-bridge in lockstep at 50 Hz over MAVLink, both interfaces (the
``actuator`` one against a vehicle that reports PX4 1.13.3: v1.14+ ignores it), one truth per row
built from config/sim.yaml with sim-bridge's own options (vehicle.overrides,
physics.motor_time_constant_s, physics.actuation_delay_s, physics.wind, physics.noise): each of
config/sim_mismatch.yaml's differences alone, then all of them; ``--sim-config`` adds rows for
given sim YAML files as they are. Each flight reports the summary's ``rmse_pos_m`` (telemetry, noise
included) and the true error (the bridge's ``--truth-log``, ``tools/true_error.py``). ``inprocess``: the paper's model as plant in-process (50 Hz
ticks, RK4 at 4 ms), disturbances set through the packed-parameter slots of a separate Model,
motor lag and actuation delay emulated. Not part of the installed API.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from offboard.jit import configure  # noqa: E402

configure()  # numba's cache folder, before any kernel import

NOISE = dict(position_std_m=0.002, velocity_std_m_s=0.01, attitude_std_rad=0.002, rate_std_rad_s=0.005)
HEAVY = dict(mass_kg=1.2)
INERTIA = dict(inertia_x_kg_m2=0.0156, inertia_y_kg_m2=0.0156, inertia_z_kg_m2=0.0299)  # +30 %
THRUST = dict(thrust_coeff_n=0.595)  # -15 %
WIND = dict(steady_ned_m_s=[2.0, 2.0, 0.5], gust_std_m_s=0.5, gust_time_constant_s=2.0, drag_coeff_n_s_m=0.3)
STEADY = dict(WIND, gust_std_m_s=0.0)
TRUTHS = {  # name -> (vehicle.overrides, physics updates)
    "perfect": ({}, {}),
    "mass +20 %": (HEAVY, {}),
    "inertia +30 %": (INERTIA, {}),
    "thrust coeff -15 %": (THRUST, {}),
    "motor lag 50 ms": ({}, {"motor_time_constant_s": 0.05}),
    "actuation delay 20 ms": ({}, {"actuation_delay_s": 0.02}),
    "steady wind 2,2,0.5 m/s, drag 0.3": ({}, {"wind": STEADY}),
    "wind 2,2,0.5 m/s, gusts 0.5, drag 0.3": ({}, {"wind": WIND}),
    "telemetry noise": ({}, {"noise": NOISE}),
    "all of the above (config/sim_mismatch.yaml)": ({**HEAVY, **INERTIA, **THRUST},
                                                    {"motor_time_constant_s": 0.05, "actuation_delay_s": 0.02,
                                                     "wind": WIND, "noise": NOISE}),
}


def sim_yaml(folder: Path, name: str, overrides: dict, physics: dict) -> str:
    c = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    c["vehicle"]["overrides"] = overrides
    for k, v in physics.items():
        if isinstance(v, dict):
            c["physics"][k].update(v)
        else:
            c["physics"][k] = v
    p = folder / (name.replace(" ", "_").replace("%", "pct").replace(",", "_").replace("/", "_") + ".yaml")
    p.write_text(yaml.safe_dump(c))
    return str(p)


def wire_run(mission: str, interface: str, sim: str, enabled: bool, rate: float = 50.0) -> dict:
    from offboard.control.mpc import ControllerConfig
    from offboard.daemon import DaemonConfig, fly
    from offboard.mission import load_mission
    from offboard.model.params import VehicleParams
    from offboard.simproc import SimProcess

    m = load_mission(ROOT / "config" / "missions" / mission)
    ctrl = ControllerConfig.load()
    ctrl = ctrl.with_(estimation=ctrl.estimation.with_(enabled=enabled))
    from true_error import true_error  # tools/true_error.py, beside this file

    log_dir = Path(tempfile.mkdtemp(prefix="estfig-"))
    cfg = DaemonConfig.load().with_(interface=interface, rate_hz=rate, lockstep=True, log_dir=str(log_dir),
                                    plots=False)
    truth_csv = log_dir / "truth.csv"
    extra = ["--config", sim, "--truth-log", str(truth_csv)]
    if interface == "actuator":
        extra += ["--px4-version", "1.13.3"]   # v1.14+ ignores SET_ACTUATOR_CONTROL_TARGET
    with SimProcess(lockstep=True, step_s=1.0 / rate, params={"COM_OBL_RC_ACT": 4}, extra_args=extra) as s:
        out = fly(cfg.with_(connect=s.connect_url), ctrl, VehicleParams.load(), m.trajectory(), m.duration_s,
                  m.name, geofence=m.geofence, start_ned_m=m.start_ned_m)
    true_mm = None
    if out["rmse_pos_m"] is not None:
        te = true_error(out["run_dir"], truth_csv)
        true_mm = None if te.get("rmse_true_pos_m") is None else te["rmse_true_pos_m"] * 1e3
    return {"result": out["result"], "rmse_mm": None if out["rmse_pos_m"] is None else out["rmse_pos_m"] * 1e3,
            "true_rmse_mm": true_mm, "fallback": out["guard"]["fallback"], "estimates": out["estimates"]}


def _mm(v) -> str:
    return f"{v:8.3f} mm" if v is not None else "     n/a   "


def cmd_wire(args) -> dict:
    folder = Path(tempfile.mkdtemp(prefix="estfig-sims-"))
    truths = {name: sim_yaml(folder, name, ov, ph) for name, (ov, ph) in TRUTHS.items()
              if not args.truths or any(k in name for k in args.truths)}
    for p in args.sim_config or []:
        truths[Path(p).name] = str(Path(p).resolve())
    rows = {}
    for name, sim in truths.items():
        for mission in args.missions:
            for interface in args.interfaces:
                r = {en: wire_run(mission, interface, sim, en) for en in (False, True)}
                rows[f"{name} | {mission} | {interface}"] = r
                e = r[True]["estimates"]
                print(f"{name:44s} {mission:16s} {interface:13s} off {_mm(r[False]['rmse_mm'])} "
                      f"(true {_mm(r[False]['true_rmse_mm'])})   on {_mm(r[True]['rmse_mm'])} "
                      f"(true {_mm(r[True]['true_rmse_mm'])})  ({r[True]['result']}, fallback {r[True]['fallback']}; "
                      f"s {e['thrust_scale']:.3f}, c {e['drag_n_s_m']:.3f}, delay {e['actuation_delay_s'] * 1e3:.0f} ms)",
                      flush=True)
    return rows


def cmd_inprocess(args) -> dict:
    from offboard.control.mpc import ControllerConfig, mpc_from_config
    from offboard.control.reference import Helix
    from offboard.model.dynamics import rk4_step_drag
    from offboard.model.params import NX, P_FORCE, P_TORQUE, P_TSCALE, VehicleParams

    p = VehicleParams.load()
    cases = {
        "perfect": {}, "force (0.5, -0.3, 0.4) N": dict(force=(0.5, -0.3, 0.4)),
        "torque (0.01, -0.02, 0.005) N m": dict(torque=(0.01, -0.02, 0.005)), "thrust scale 0.85": dict(s=0.85),
        "mass +20 %": dict(truth=p.with_(**HEAVY)), "inertia +30 %": dict(truth=p.with_(**INERTIA)),
        "motor lag 50 ms": dict(lag=0.05), "actuation delay 20 ms": dict(delay=0.02),
        "lag 50 ms + delay 20 ms": dict(lag=0.05, delay=0.02),
    }
    h = 0.004
    rows = {}
    for name, c in cases.items():
        res = {}
        for enabled in (False, True):
            truth = c.get("truth", p)
            prm = truth.as_array()
            prm[P_FORCE:P_FORCE + 3] = c.get("force", (0, 0, 0))
            prm[P_TORQUE:P_TORQUE + 3] = c.get("torque", (0, 0, 0))
            prm[P_TSCALE] = c.get("s", 1.0)
            cfg = ControllerConfig.load()
            cfg = cfg.with_(estimation=cfg.estimation.with_(enabled=enabled))
            mpc = mpc_from_config(p, cfg, Helix(), 20.0)
            x = np.zeros(NX)
            u_act = np.full(4, p.u_hover)
            lagged = u_act.copy()
            queue = []
            out, scr = np.zeros(NX), np.zeros((5, NX))
            errs = []
            for k in range(1000):
                t = 0.02 * k
                r = mpc.step(x, t)
                queue.append((t + c.get("delay", 0.0), r.u.copy()))
                for j in range(5):
                    ts = t + j * h
                    while queue and queue[0][0] <= ts + 1e-9:
                        u_act = queue.pop(0)[1]
                    lag = c.get("lag", 0.0)
                    lagged = lagged + (u_act - lagged) * (1 - np.exp(-h / lag)) if lag > 0 else u_act
                    rk4_step_drag(x, lagged, prm, h, np.zeros(3), 0.0, out, scr)
                    x = out.copy()
                if not np.all(np.isfinite(x)) or np.abs(x[6:8]).max() > 1.5:
                    errs = [np.inf]
                    break
                if t + 0.02 >= 5.0:
                    errs.append(np.linalg.norm(x[:3] - mpc.reference.at(t + 0.02)[0][0, :3]))
            res[enabled] = float(np.sqrt(np.mean(np.square(errs)))) * 1e3
        rows[name] = res
        print(f"{name:34s} off {res[False]:9.3f} mm   on {res[True]:8.4f} mm", flush=True)
    return rows


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("wire")
    w.add_argument("--missions", nargs="+", default=["helix.yaml", "lemniscate.yaml"])
    w.add_argument("--sim-config", nargs="*", help="more sim YAML files, each a row as it is")
    w.add_argument("--truths", nargs="*", help="only the built-in truths whose name contains one of these")
    w.add_argument("--interfaces", nargs="+", default=["attitude_rate", "actuator"])
    w.add_argument("--json")
    i = sub.add_parser("inprocess")
    i.add_argument("--json")
    args = ap.parse_args()
    rows = cmd_wire(args) if args.cmd == "wire" else cmd_inprocess(args)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
