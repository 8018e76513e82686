"""The estimator in the daemon, over MAVLink against sim-bridge in lockstep (issue 9 items 5-6)."""
import csv
import json
import os
from pathlib import Path

import numpy as np
import pytest
import yaml

os.environ.setdefault("MAVLINK20", "1")

from offboard.control.mpc import ControllerConfig  # noqa: E402
from offboard.daemon import DaemonConfig, fly  # noqa: E402
from offboard.guard import Action, Guard, GuardConfig  # noqa: E402
from offboard.mission import load_mission  # noqa: E402
from offboard.model.params import VehicleParams  # noqa: E402
from offboard.runlog import COLUMNS  # noqa: E402
from offboard.simproc import SimProcess  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def sim_config(tmp_path, **physics) -> str:
    """A sim YAML: the project's config/sim.yaml with vehicle overrides (truth != model)."""
    c = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    c["vehicle"]["overrides"] = physics.pop("overrides", {})
    c["physics"].update(physics)
    p = tmp_path / "sim.yaml"
    p.write_text(yaml.safe_dump(c))
    return str(p)


def wire_flight(tmp_path, mission, interface, sim_yaml, enabled=True, rate=50.0, plots=False):
    m = load_mission(ROOT / "config" / "missions" / mission)
    params = VehicleParams.load()
    ctrl = ControllerConfig.load()
    ctrl = ctrl.with_(estimation=ctrl.estimation.with_(enabled=enabled))
    cfg = DaemonConfig.load().with_(interface=interface, rate_hz=rate, lockstep=True, log_dir=str(tmp_path),
                                    plots=plots)
    with SimProcess(lockstep=True, step_s=1.0 / rate, params={"COM_OBL_RC_ACT": 4},
                    extra_args=["--config", sim_yaml],
                    px4_version="1.13.3" if interface == "actuator" else None) as sim:  # actuator: PX4 <= 1.13
        return fly(cfg.with_(connect=sim.connect_url), ctrl, params, m.trajectory(), m.duration_s, m.name,
                   geofence=m.geofence, start_ned_m=m.start_ned_m)


@pytest.mark.parametrize("interface", ["attitude_rate", "actuator"])
def test_heavier_vehicle_estimated_logged_and_flown(tmp_path, interface):
    """Truth 20 % heavier than the model (vehicle.overrides mass_kg 1.2), lemniscate at 50 Hz:
    with estimation the thrust scale settles at 1/1.2 (within 4 %) and the RMSE after 5 s is
    below 5 mm (without: above 10 cm, measured 35 cm); every tick logs the estimates, the summary
    reports them with units, estimates.png is drawn; no fallback, no estimate out of range."""
    sim = sim_config(tmp_path, overrides={"mass_kg": 1.2})
    s = wire_flight(tmp_path, "lemniscate.yaml", interface, sim, plots=True)
    assert s["result"] == "completed", s["events"]
    assert s["guard"]["fallback"] == 0 and s["guard"]["hover"] == 0
    e = s["estimates"]
    assert e["enabled"] and e["rotation"] == ("telemetry" if interface == "attitude_rate" else "model")
    assert e["thrust_scale"] == pytest.approx(1 / 1.2, rel=0.04), e
    assert e["out_of_range_events"] == 0 and e["samples"] > 1500
    assert s["rmse_pos_m"] < 0.005, s["rmse_pos_m"]
    assert Path(s["files"]["estimates"]).exists()
    with open(s["files"]["csv"]) as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == COLUMNS
    mission = [r for r in rows if r["phase"] == "mission"]
    assert all(r["est_thrust_scale"] != "" for r in mission[1:])
    summary = json.loads(Path(s["run_dir"], "summary.json").read_text())
    assert summary["estimates"]["thrust_scale"] == e["thrust_scale"]


def test_perfect_model_at_10_hz_fuses_the_vehicles_30_hz_states(tmp_path):
    """The demo's case (`offboard demo --interface attitude_rate`): perfect model, the paper helix
    from the ground, 10 Hz, attitude_rate, estimation on. The vehicle streams ODOMETRY at 30 Hz inside
    each 0.1 s lockstep step, so the filter fuses three samples per tick; with one per tick it
    predicted 100 ms of rotation under the plan's torques (which the vehicle's rate loop does not
    apply), learned a drag of 0.013 N s/m at the saturated start and tracked to 0.41 mm. Here: RMSE
    after 5 s below 0.285 mm (issue 9: 1.5 x the 0.19 mm of the build without estimation; measured
    0.033 mm), the estimates neutral (drag below 0.002 N s/m, thrust scale within 0.5 %), and at
    least 2.5 samples fused per tick."""
    s = wire_flight(tmp_path, "helix.yaml", "attitude_rate", str(ROOT / "config" / "sim.yaml"), rate=10.0)
    assert s["result"] == "completed", s["events"]
    assert s["guard"]["fallback"] == 0
    e = s["estimates"]
    assert s["rmse_pos_m"] < 0.285e-3, (s["rmse_pos_m"], e)
    assert e["drag_n_s_m"] < 0.002 and e["thrust_scale"] == pytest.approx(1.0, abs=0.005), e
    assert e["samples"] >= 2.5 * s["ticks"], (e["samples"], s["ticks"])


def test_heavier_vehicle_without_estimation_stays_off(tmp_path):
    sim = sim_config(tmp_path, overrides={"mass_kg": 1.2})
    s = wire_flight(tmp_path, "lemniscate.yaml", "attitude_rate", sim, enabled=False)
    assert s["result"] == "completed"
    assert s["rmse_pos_m"] > 0.1
    assert s["estimates"] == {"enabled": False}
    with open(s["files"]["csv"]) as f:
        rows = list(csv.DictReader(f))
    assert all(r["est_thrust_scale"] == "" for r in rows)


@pytest.mark.parametrize("action", ["warn", "hold"])
def test_guard_on_an_estimate_out_of_range(params, action):
    g = Guard(GuardConfig(estimate_out_of_range=action), params)
    x = [0.0] * 12
    u = [params.u_hover] * 4
    assert g.decide(0.0, 0.0, x, u, False) is Action.PASS
    g.estimate_out_of_range(["force"])
    assert g.faults["estimate_out_of_range"] == 1
    if action == "warn":
        assert g.decide(0.02, 0.0, x, u, False) is Action.PASS
    else:
        assert g.decide(0.02, 0.0, x, u, False) is Action.FALLBACK
        assert g.fallback_action == "hold" and "force" in g.fallback_reason


def test_gusts_alone_noiseless_telemetry_trusted(tmp_path):
    """config/sim_mismatch.yaml's wind alone (steady (2, 2, 0.5) m/s, 0.5 m/s gusts of 2 s on
    0.3 N s/m of drag), no telemetry noise: the sim's ODOMETRY reports zero variances, which the
    filter takes as exact (R floored at 1e-5) instead of the configured EKF-level 2 cm. The paper
    helix at 50 Hz, attitude_rate: RMSE after 5 s below 7 mm (measured 4.67 mm; with the configured
    R 11.0 mm), the drag learned within 15 % of the truth's 0.3 N s/m."""
    wind = {"steady_ned_m_s": [2.0, 2.0, 0.5], "gust_std_m_s": 0.5, "gust_time_constant_s": 2.0,
            "drag_coeff_n_s_m": 0.3}
    c = yaml.safe_load((ROOT / "config" / "sim.yaml").read_text())
    c["physics"]["wind"].update(wind)
    sim = tmp_path / "gusts.yaml"
    sim.write_text(yaml.safe_dump(c))
    s = wire_flight(tmp_path, "helix.yaml", "attitude_rate", str(sim))
    assert s["result"] == "completed", s["events"]
    assert s["guard"]["fallback"] == 0
    assert s["rmse_pos_m"] < 0.007, s["rmse_pos_m"]
    assert s["estimates"]["drag_n_s_m"] == pytest.approx(0.3, rel=0.15), s["estimates"]


def test_paper_helix_from_the_ground_under_the_shipped_mismatch(tmp_path):
    """The shipped config/sim_mismatch.yaml (heavier, weaker rotors, lag, delay, wind, telemetry
    noise), the paper helix from rest on the ground with the actuator interface at 50 Hz. The
    model has no ground: on it the MPC kept asking for the moment that tilts toward the reference
    (1.41 m away), the ground held the vehicle level, and the rotors' differential thrust was all
    there when the collective reached the weight: the vehicle flipped at lift-off (pitch 1.14 rad),
    touched down, bounced and left the fence (RMSE 12 m). Now: on the ground the MPC's collective
    only (equal rotors), the filter follows the samples there, and the thrust scale starts from
    the vehicle's hover thrust (MPC_THR_HOVER): completed, RMSE after 5 s below 20 mm (7.9 mm)."""
    m = load_mission(ROOT / "config" / "missions" / "helix.yaml")
    params = VehicleParams.load()
    ctrl = ControllerConfig.load()
    cfg = DaemonConfig.load().with_(interface="actuator", rate_hz=50.0, lockstep=True, log_dir=str(tmp_path),
                                    plots=False)
    with SimProcess(lockstep=True, step_s=0.02, params={"COM_OBL_RC_ACT": 4},
                    extra_args=["--config", str(ROOT / "config" / "sim_mismatch.yaml")], px4_version="1.13.3") as sim:
        s = fly(cfg.with_(connect=sim.connect_url), ctrl, params, m.trajectory(), m.duration_s, m.name,
                geofence=m.geofence, start_ned_m=m.start_ned_m)
    assert s["result"] == "completed", s["events"]
    assert s["guard"]["fallback"] == 0
    assert s["rmse_pos_m"] < 0.02, s["rmse_pos_m"]  # measured 7.9 mm (issue 9: <= 1 cm)
    assert s["preflight"]["thrust_scale_prior"] == pytest.approx(0.708, abs=0.01)
    with open(s["files"]["csv"]) as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] == "mission"]
    t = np.array([float(r["t_mission_s"]) for r in rows])
    x = np.array([[float(r[f"x{i}"]) for i in range(12)] for r in rows])
    u = np.array([[float(r[f"u{i}"]) for i in range(4)] for r in rows])
    lift = int(np.argmax(x[:, 2] > 0.05))
    assert lift > 0
    # resting on the ground before lift-off: no moments asked for (equal rotors)
    ground = (t < t[lift]) & (x[:, 2] < 0.005) & (np.abs(x[:, 5]) < 0.1)
    assert np.count_nonzero(ground) > 10
    assert np.all(np.ptp(u[ground], axis=1) < 1e-9)


def test_paper_helix_from_the_ground_under_the_mismatch_seed_7(tmp_path):
    """The same flight with the sim's seed 7 (other gusts and telemetry noise). The saturated
    lift-off toward a reference 1.41 m away is the most aggressive moment of the flight, and the
    truth's 50 ms motor lag + 20 ms delay act on it while the delay the estimator predicts with is
    still its start value 0: the identifier waited for half a second of airborne data before it
    could switch, the filter explained the late rotation by a torque (0.25 N m within 80 ms) and
    the MPC, predicting no delay, drove the rotors bang-bang: roll past 150 deg, touchdowns,
    geofence fallback (RMSE 7.7 m; seeds 6-12 failed alike, 0.2-13 m). Now the delay switches
    early on decisive evidence (likelihood ratio >= 100): within a quarter second of lift-off it
    is 40-60 ms, the tilt stays below 0.8 rad, the vehicle never touches down again, RMSE < 30 mm
    (measured 16 mm)."""
    m = load_mission(ROOT / "config" / "missions" / "helix.yaml")
    cfg = DaemonConfig.load().with_(interface="actuator", rate_hz=50.0, lockstep=True, log_dir=str(tmp_path),
                                    plots=False)
    with SimProcess(lockstep=True, step_s=0.02, params={"COM_OBL_RC_ACT": 4}, px4_version="1.13.3",
                    extra_args=["--config", str(ROOT / "config" / "sim_mismatch.yaml"), "--seed", "7"]) as sim:
        s = fly(cfg.with_(connect=sim.connect_url), ControllerConfig.load(), VehicleParams.load(), m.trajectory(),
                m.duration_s, m.name, geofence=m.geofence, start_ned_m=m.start_ned_m)
    assert s["result"] == "completed", s["events"]
    assert s["guard"]["fallback"] == 0
    assert s["rmse_pos_m"] < 0.03, s["rmse_pos_m"]
    with open(s["files"]["csv"]) as f:
        rows = [r for r in csv.DictReader(f) if r["phase"] == "mission"]
    t = np.array([float(r["t_mission_s"]) for r in rows])
    x = np.array([[float(r[f"x{i}"]) for i in range(12)] for r in rows])
    delay_s = np.array([float(r["est_delay_s"]) for r in rows])
    lift = int(np.argmax(x[:, 2] > 0.01))
    assert 0 < lift and t[lift] < 0.5
    airborne = t > t[lift] + 0.3
    assert np.all(x[airborne, 2] > 0.05), t[airborne][x[airborne, 2] <= 0.05][:3]  # no touchdown
    assert np.max(np.abs(x[t > t[lift], 6:8])) < 0.8
    soon = int(np.argmax(t >= t[lift] + 0.25))
    assert 0.035 <= delay_s[soon] <= 0.065, delay_s[lift:soon + 1]


def _figure_truths():
    """tools/estimation_figures.py's truths: config/sim_mismatch.yaml's differences one at a time (one
    home for the table in docs/estimation.md and this test)."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("estimation_figures", ROOT / "tools" / "estimation_figures.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


_FIG = _figure_truths()
_ALONE = [name for name in _FIG.TRUTHS if not name.startswith("all of")]


@pytest.mark.slow  # 40 lockstep flights: ~3 min on two workers
@pytest.mark.parametrize("interface", ["attitude_rate", "actuator"])
@pytest.mark.parametrize("mission", ["helix.yaml", "lemniscate.yaml"])
@pytest.mark.parametrize("truth", _ALONE)
def test_each_disturbance_alone_within_a_centimetre(tmp_path, truth, mission, interface):
    """Issue 9: each of config/sim_mismatch.yaml's differences alone, lockstep 50 Hz, the shipped
    controller: completed, no fallback, RMSE after 5 s within 1 cm (docs/estimation.md's table:
    at most 5.4 mm, the gusts 4.0-5.1 mm, the telemetry noise 4.4-5.4 mm)."""
    overrides, physics = _FIG.TRUTHS[truth]
    sim = _FIG.sim_yaml(tmp_path, truth, overrides, physics)
    s = wire_flight(tmp_path, mission, interface, sim)
    assert s["result"] == "completed", s["events"]
    assert s["guard"]["fallback"] == 0
    assert s["rmse_pos_m"] <= 0.01, s["rmse_pos_m"]
