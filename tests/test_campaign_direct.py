"""Direct mode: the fast stepping against the Python objects it stands for, and single flights.

sim_bridge/direct.py's kernel against Vehicle.step + Autopilot.update; offboard/campaign/fastpath.py
against the daemon's telemetry decoding and Guard; whole flights fast == slow; seeds; delay; loss.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from offboard.campaign.direct import odometry_state
from offboard.campaign.fastpath import ODO_OK, FastGuard, odometry_state_fast
from offboard.campaign.flight import fly_flight
from offboard.campaign.spec import campaign_from_text
from offboard.config import default_config_dir
from offboard.daemon import DaemonConfig
from offboard.guard import Guard
from offboard.model.params import VehicleParams
from sim_bridge.autopilot import Mode, Setpoint
from sim_bridge.config import SimConfig, WindConfig
from sim_bridge.direct import DirectSim

CFG = default_config_dir()


def _cfg(seed=7, lag=0.03, gust=0.5, noise=0.0):
    cfg = SimConfig.load()
    ph = dataclasses.replace(cfg.physics, motor_time_constant_s=lag, seed=seed,
                             wind=WindConfig(steady_ned_m_s=(2.0, 1.0, 0.0), gust_std_m_s=gust,
                                             gust_time_constant_s=2.0, drag_coeff_n_s_m=0.3),
                             noise=dataclasses.replace(cfg.physics.noise, position_std_m=noise,
                                                       velocity_std_m_s=noise, attitude_std_rad=noise,
                                                       rate_std_rad_s=noise))
    return cfg.with_changes(physics=ph)


def _fly(cfg, fast: bool, kind: str, periods=150):
    """An open-loop-ish flight through every branch: prestream disarmed, OFFBOARD, arm, take off,
    fly, and (actuator) come down and land, touching down mid-period."""
    s = DirectSim(cfg, fast=fast)
    for _ in range(5):
        s.setpoint(Setpoint("rates", s.t_s, thrust_01=0.0, rates_paper_rad_s=(0.0, 0.0, 0.0)))
        s.advance(25)
    assert s.set_mode(Mode.OFFBOARD) == 0 and s.arm(True) == 0
    xs = []
    for k in range(periods):
        t = s.t_s
        x = s.vehicle.x
        if kind == "actuator":
            up = 3.7 if k < 60 else 3.2
            u = up + 0.2 * np.sin(np.arange(4) + 0.1 * k) - 0.5 * x[5]
            sp = Setpoint("actuator", t, u=tuple(u))
        elif kind == "rates":
            sp = Setpoint("rates", t, thrust_01=0.53 - 0.05 * x[5], rates_paper_rad_s=(
                0.3 * math.sin(0.2 * k) - x[6], 0.2 * math.cos(0.3 * k) - x[7], 0.1))
        else:
            sp = Setpoint("position", t, position_paper_m=(math.sin(0.05 * k), math.cos(0.05 * k) - 1, 1.0 + 0.01 * k),
                          velocity_paper_m_s=(0.05 * math.cos(0.05 * k), -0.05 * math.sin(0.05 * k), 0.1),
                          accel_paper_m_s2=(0.0, 0.0, 0.0), yaw_paper_rad=0.1, yaw_rate_paper_rad_s=0.0)
        s.setpoint(sp)
        s.advance(25)
        xs.append(np.concatenate([s.vehicle.x, s.vehicle.u, s.vehicle.gust_paper_m_s, [s.vehicle.on_ground]]))
    return np.array(xs), s


@pytest.mark.parametrize("kind", ["actuator", "rates", "position"])
def test_kernel_steps_like_the_python_objects(kind):
    cfg = _cfg()
    a, sa = _fly(cfg, True, kind)
    b, sb = _fly(cfg, False, kind)
    assert sa.kernel_steps > 0.5 * sa.steps and sb.kernel_steps == 0
    if kind == "position":   # hypot / norm: libm vs numpy may differ in the last bit
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-10)
    else:
        np.testing.assert_array_equal(a, b)
    assert sa.autopilot.mode == sb.autopilot.mode and sa.autopilot.armed == sb.autopilot.armed
    assert sa.autopilot._flown == sb.autopilot._flown and sa.messages == sb.messages
    if kind == "actuator":   # it came down: landing detection and the disarm timer ran the same
        assert sa.vehicle.on_ground and any("Landing detected" in m for _, _, m in sa.messages)


def test_offboard_loss_failsafe_at_the_same_step():
    cfg = _cfg(gust=0.0)
    out = []
    for fast in (True, False):
        s = DirectSim(cfg, fast=fast)
        s.setpoint(Setpoint("actuator", 0.0, u=(0.0,) * 4))
        s.advance(25)
        s.set_mode(Mode.OFFBOARD)
        s.arm(True)
        s.setpoint(Setpoint("actuator", s.t_s, u=(3.8,) * 4))
        s.advance(400)   # no setpoint for 1.6 s: COM_OF_LOSS_T = 1 s -> failsafe
        out.append((s.autopilot.mode, s.autopilot.failsafe_count, s.vehicle.x.copy(), s.messages))
    assert out[0][0] == out[1][0] != Mode.OFFBOARD and out[0][1] == out[1][1] == 1
    np.testing.assert_array_equal(out[0][2], out[1][2])
    assert out[0][3] == out[1][3]


def test_measure_is_sensors_measure():
    from sim_bridge.vehicle import Sensors
    cfg = _cfg(noise=0.01)
    s = DirectSim(cfg)
    ref = Sensors(cfg.physics.noise, np.random.default_rng(np.random.SeedSequence(cfg.physics.seed).spawn(2)[1]))
    s.vehicle.x[:] = [1.0, -2.0, 3.0, 0.5, 0.1, -0.2, 0.1, -0.2, 3.0, 0.3, -0.1, 0.2]
    for _ in range(3):
        a = s.measure()
        np.testing.assert_array_equal(s.measure()["position_ned_m"], a["position_ned_m"])  # one draw per step
        b = ref.measure(s.vehicle.x)
        for k in b:
            np.testing.assert_array_equal(a[k], b[k])
        s.steps += 1


def test_fast_odometry_is_the_daemons_decoding():
    from offboard.link.telemetry import SINGULAR_COS_PITCH, TelemetryError
    rng = np.random.default_rng(3)
    out = np.zeros(12)
    for _ in range(500):
        x = np.concatenate([rng.uniform(-20, 20, 3), rng.uniform(-5, 5, 3), rng.uniform(-0.8, 0.8, 2),
                            rng.uniform(-4, 4, 1), rng.uniform(-2, 2, 3)])
        n = rng.standard_normal(12) * 0.01
        o = _measure_like(x, n)
        ref, _ = odometry_state(o, 1.0)
        assert odometry_state_fast(x, n, out, SINGULAR_COS_PITCH) == ODO_OK
        np.testing.assert_allclose(out, ref, rtol=2e-7, atol=2e-7)   # float32 on the wire
    assert odometry_state_fast(np.full(12, np.nan), np.zeros(12), out, SINGULAR_COS_PITCH) != ODO_OK
    # near +-90 deg pitch both refuse (the daemon's SINGULAR_COS_PITCH), a little further both decode
    for pitch, refused in ((math.pi / 2 - 2e-4, True), (math.pi / 2 - 5e-3, False)):
        x = np.zeros(12)
        x[7] = pitch
        try:
            odometry_state(_measure_like(x, np.zeros(12)), 1.0)
            ok = True
        except TelemetryError:
            ok = False
        assert ok != refused and (odometry_state_fast(x, np.zeros(12), out, SINGULAR_COS_PITCH) == ODO_OK) == ok


def _measure_like(x, n):
    from offboard.model import frames
    ned = frames.state_paper_to_ned(x)
    rate = frames.body_paper_to_frd(frames.body_rates_from_euler_rates(x[6:9], x[9:12]))
    e = ned["euler_ned_rad"] + n[6:9]
    e[2] = (e[2] + math.pi) % (2 * math.pi) - math.pi
    return {"position_ned_m": ned["position_ned_m"] + n[0:3], "velocity_ned_m_s": ned["velocity_ned_m_s"] + n[3:6],
            "euler_ned_rad": e, "quat_ned": frames.quat_from_euler(e), "body_rate_frd_rad_s": rate + n[9:12]}


def test_fast_guard_decides_like_guard():
    from offboard.geofence import Geofence
    p = VehicleParams.load()
    d = DaemonConfig.load()
    fence = Geofence(-3.0, 3.0, -3.0, 3.0, 0.0, 5.0)
    rng = np.random.default_rng(1)
    a, b = FastGuard(d.guard, p, fence), Guard(d.guard, p, fence)
    for k in range(3000):
        x = np.concatenate([rng.uniform(-4, 4, 3), rng.uniform(-1, 1, 9)])
        u = rng.uniform(-0.5, 7.5, 4) if k % 3 == 0 else rng.uniform(0, 7, 4)
        if k % 97 == 0:
            x[4] = np.nan
        if k % 89 == 0:
            u = None
        failed = k % 13 == 0
        t = 0.1 * k
        assert a.decide(t, 0.0, x, u, failed) == b.decide(t, 0.0, x, u, failed)
        assert a.counts == b.counts and a.faults == b.faults and a._fault_since == b._fault_since
        if a.fallback_reason:
            assert a.fallback_reason == b.fallback_reason
            a, b = FastGuard(d.guard, p, fence), Guard(d.guard, p, fence)


SHORT = f"""\
name: short
flights: 6
seed: 11
missions: {CFG / 'missions' / 'takeoff_hover_land.yaml'}
controllers:
  - {{name: rates, interface: attitude_rate}}
  - {{name: act, interface: actuator}}
  - {{name: px4, type: px4_position}}
parameters:
  mass_kg: {{uniform: [0.9, 1.15]}}
  inertia_scale: {{uniform: [0.8, 1.25]}}
  thrust_coeff_n: {{uniform: [0.66, 0.74]}}
  motor_time_constant_s: {{uniform: [0.0, 0.03]}}
  wind_speed_m_s: {{uniform: [0.0, 3.0]}}
  wind_from_deg: {{uniform: [0.0, 360.0]}}
  wind_drag_coeff_n_s_m: 0.3
  gust_std_m_s: {{uniform: [0.0, 0.5]}}
  noise_position_std_m: 0.003
  noise_rate_std_rad_s: 0.005
  start_offset_m: {{uniform: [0.0, 0.6]}}
  start_offset_bearing_deg: {{uniform: [0.0, 360.0]}}
success: {{rmse_from_s: 2.0}}
"""


def _strip(row):
    return {k: v for k, v in row.items() if not k.endswith("_wall_s")}


def test_whole_flights_fast_equals_slow_and_repeat():
    c = campaign_from_text(SHORT, "short.yaml")
    for j in range(3):
        a = fly_flight(c, 1, j)
        b = fly_flight(c, 1, j, fast=False)
        if c.controllers[j].type == "px4_position":   # its kernel agrees to rounding (hypot / norm)
            for k, v in _strip(a).items():
                assert v == pytest.approx(b[k], rel=1e-9, abs=1e-12) if isinstance(v, float) else v == b[k], k
        else:
            assert _strip(a) == _strip(b), j
        assert a["result"] == "completed" and a["success"], a
        assert _strip(fly_flight(c, 1, j)) == _strip(a)               # same seed, same row
        assert fly_flight(c, 2, j)["rmse_pos_m"] != a["rmse_pos_m"]   # another flight, another row


def test_actuation_delay_is_the_sims_and_packet_loss():
    text = SHORT.replace("  noise_position_std_m: 0.003", "  noise_position_std_m: 0.003\n  actuation_delay_s: 0.02")
    c = campaign_from_text(text, "d.yaml")
    c0 = campaign_from_text(SHORT, "s.yaml")
    from offboard.campaign.flight import truth_config
    assert truth_config(c, 0)[0].physics.actuation_delay_s == 0.02    # the sim's own key, both modes
    a, b = fly_flight(c, 0, 0), fly_flight(c0, 0, 0)
    assert a["result"] == b["result"] == "completed" and a["rmse_pos_m"] != b["rmse_pos_m"]
    assert _strip(fly_flight(c, 0, 0, fast=False)) == _strip(a)     # kernel == Python objects with the FIFO
    # the sim's FIFO: a setpoint that arrives at step s acts from the first step at or after s + 0.02 s
    cfg = SimConfig.load()
    cfg = cfg.with_changes(physics=dataclasses.replace(cfg.physics, actuation_delay_s=0.02))
    for fast in (True, False):
        s = DirectSim(cfg, fast=fast)
        s.advance(3)
        s.setpoint(Setpoint("actuator", s.t_s, u=(0.0,) * 4))
        s.advance(5)   # the updates at steps 3..7 hold it
        assert s.autopilot.setpoint is None
        s.advance(1)   # the update at step 8 = 3 + 0.02 s / 4 ms releases it
        assert s.autopilot.setpoint is not None and s.autopilot.last_setpoint_t_s == pytest.approx(3 * s.dt_s + 0.02)
    # packet loss: about the asked fraction of each kind, repeatable
    lossy = campaign_from_text(SHORT.replace("  start_offset_m:", "  packet_loss: 0.15\n  start_offset_m:"), "l.yaml")
    r = fly_flight(lossy, 0, 0)
    assert 0.05 * r["ticks"] < r["setpoints_lost"] < 0.3 * r["ticks"]
    assert 0.05 * r["ticks"] < r["states_lost"] < 0.3 * r["ticks"]
    assert _strip(fly_flight(lossy, 0, 0)) == _strip(r)


def test_fast_rates_setpoint_is_the_daemons_encoding():
    from offboard.campaign.direct import _rates_sp
    from offboard.campaign.fastpath import rates_setpoint_fast
    from offboard.link.setpoints import SetpointError, rate_thrust_from_plan
    p = VehicleParams.load()
    rng = np.random.default_rng(4)
    out = np.zeros(4)
    refused = 0
    for k in range(2000):
        xt = np.concatenate([rng.uniform(-5, 5, 6), rng.uniform(-1.2, 1.2, 3), rng.uniform(-20, 20, 3)])
        u = rng.uniform(-3.0, 10.0, 4)
        ok = rates_setpoint_fast(xt, u, p.u_max, out)
        try:
            make = _rates_sp(rate_thrust_from_plan(xt, u, p), Setpoint)
        except SetpointError:
            make = None
        if make is None:
            refused += 1
            assert not ok
            continue
        assert ok
        sp = make(1.0)
        assert sp.thrust_01 == out[3] and sp.rates_paper_rad_s == tuple(out[:3])
    assert 100 < refused < 1900


def test_self_check_turns_the_kernel_off_when_the_autopilot_changes(monkeypatch):
    from sim_bridge import direct as sd
    from sim_bridge.autopilot import Autopilot
    monkeypatch.setattr(sd, "_SELF_CHECK", {})
    assert sd.self_check() == (True, "")
    monkeypatch.setattr(sd, "_SELF_CHECK", {})
    real = Autopilot._euler_rate_control

    def changed(self, thrust_n, rate_sp):   # e.g. a rate loop with a new term on another branch
        return real(self, thrust_n, rate_sp) * 0.999
    monkeypatch.setattr(Autopilot, "_euler_rate_control", changed)
    ok, why = sd.self_check()
    assert not ok and "rates" in why
    assert DirectSim(SimConfig.load()).fast is False


# ---------------------------------------------------------------------------------------------- new sim features
def _featured_cfg(kind_of_truth: str):
    """Every truth feature of this sim_bridge on: paper ("+" layout: the kernel) with thrust scale,
    battery sag, actuation delay, an EKF origin offset and reset; or the rigid_body truth
    (config/sim_quad_x.yaml: the Python objects)."""
    from sim_bridge.config import EstimatorConfig
    if kind_of_truth == "paper":
        cfg = _cfg(noise=0.01)
        ph = dataclasses.replace(cfg.physics, thrust_scale=0.93, actuation_delay_s=0.011)
    else:
        cfg = SimConfig.load(CFG / "sim_quad_x.yaml")
        ph = dataclasses.replace(cfg.physics, seed=5, actuation_delay_s=0.011,
                                 wind=dataclasses.replace(cfg.physics.wind, steady_ned_m_s=(1.0, -1.0, 0.0),
                                                          gust_std_m_s=0.3, drag_coeff_n_s_m=0.2),
                                 noise=_cfg(noise=0.01).physics.noise)
    bat = dataclasses.replace(cfg.battery, sag=True, internal_resistance_ohm=0.04, initial_charge_fraction=0.7)
    est = EstimatorConfig(start_local_ned_m=(3.0, -2.0, 0.5), reset_at_s=1.7, reset_position_ned_m=(0.4, 0.2, -0.1),
                          reset_yaw_rad=0.2)
    return cfg.with_changes(physics=ph, battery=bat, estimator=est)


def _bridge(cfg):
    from offboard.simproc import free_udp_port
    from sim_bridge.config import LinkConfig
    from sim_bridge.endpoint import SimBridge
    return SimBridge(dataclasses.replace(cfg, link=LinkConfig(listen_port=0, target_port=free_udp_port())))


class _BridgeAsDirect:
    """SimBridge driven like DirectSim (what its handlers and lockstep do), for the comparison."""

    def __init__(self, b):
        self.b = b
        self.vehicle, self.autopilot, self.battery = b.vehicle, b.autopilot, b.vehicle.battery

    t_s = property(lambda self: self.b.t_s)

    def setpoint(self, sp):
        self.b.autopilot.on_setpoint(sp)

    def set_mode(self, mode):
        return self.b.autopilot.command_set_mode(mode, self.b.t_s)

    def arm(self, arm=True):
        return self.b.autopilot.command_arm(arm, False, self.b.t_s)

    def advance(self, n):
        self.b.advance(n)

    def measure(self):
        return self.b.obs()


def _fly_featured(s, kind: str, hover_u: float, periods=80):
    out = []
    for _ in range(5):
        s.setpoint(Setpoint("rates", s.t_s, thrust_01=0.0, rates_paper_rad_s=(0.0, 0.0, 0.0)))
        s.advance(25)
    assert s.set_mode(Mode.OFFBOARD) == 0
    for _ in range(3):   # disarmed in OFFBOARD (the daemon waits for the HEARTBEAT showing it)
        s.setpoint(Setpoint("rates", s.t_s, thrust_01=0.0, rates_paper_rad_s=(0.0, 0.0, 0.0)))
        s.advance(25)
    assert s.arm(True) == 0
    for k in range(periods):
        x = s.vehicle.x
        if kind == "actuator":
            u = hover_u * (1.6 if k < 40 else 1.05) + 0.1 * np.sin(np.arange(4) + 0.1 * k) - 0.5 * x[5]
            sp = Setpoint("actuator", s.t_s, u=tuple(u))
        elif kind == "rates":
            sp = Setpoint("rates", s.t_s, thrust_01=0.66 - 0.05 * x[5], rates_paper_rad_s=(
                0.3 * math.sin(0.2 * k) - x[6], 0.2 * math.cos(0.3 * k) - x[7], 0.1))
        else:
            sp = Setpoint("position", s.t_s, position_paper_m=(math.sin(0.05 * k), 0.5, 1.0 + 0.01 * k),
                          velocity_paper_m_s=(0.05 * math.cos(0.05 * k), 0.0, 0.1),
                          accel_paper_m_s2=(0.0, 0.0, 0.0), yaw_paper_rad=0.1, yaw_rate_paper_rad_s=0.0)
        s.setpoint(sp)
        s.advance(25)
        o = s.measure()
        v = s.vehicle
        rotors = v.u_eff if v.model == "paper" else np.concatenate([v.omega_rad_s, v.s])
        out.append(np.concatenate([v.x, rotors, [s.battery.consumed_mah, s.battery.current_a,
                                                                   float(s.vehicle.on_ground)]]
                                  + [np.ravel(o[k]) for k in sorted(o)]))
    return np.array(out)


@pytest.mark.parametrize("truth, kind", [("paper", "actuator"), ("paper", "rates"), ("paper", "position"),
                                         ("rigid_body", "actuator"), ("rigid_body", "rates")])
def test_direct_sim_steps_like_sim_bridge(truth, kind):
    """DirectSim (kernel and Python objects) against SimBridge itself, with thrust scale, battery
    sag, actuation delay, wind, gusts, noise and an EKF origin offset and reset; the rigid_body truth
    has no kernel and runs through the Python objects."""
    cfg = _featured_cfg(truth)
    hover_u = cfg.vehicle.u_hover
    fast = DirectSim(cfg, fast=True)
    assert fast.fast is (truth == "paper")
    a = _fly_featured(fast, kind, hover_u)
    b = _fly_featured(DirectSim(cfg, fast=False), kind, hover_u)
    with _bridge(cfg) as br:
        c = _fly_featured(_BridgeAsDirect(br), kind, hover_u)
    assert np.all(np.isfinite(c)) and c[:, 2].max() > 0.3, "it flew"
    np.testing.assert_array_equal(b, c)             # DirectSim's Python path is SimBridge
    if truth == "paper":
        assert fast.kernel_steps > 0.5 * fast.steps
    if kind == "position":
        np.testing.assert_allclose(a, c, rtol=0, atol=1e-9)
    else:
        np.testing.assert_array_equal(a, c)
    assert fast.estimator.reset_counter == 1 and fast.battery.charge_fraction < 0.7


def test_a_start_too_far_is_the_daemons_abort_not_an_error():
    c = campaign_from_text(SHORT.replace("start_offset_m: {uniform: [0.0, 0.6]}", "start_offset_m: 1.5"), "far.yaml")
    r = fly_flight(c, 0, 0)
    assert r["result"].startswith("aborted: vehicle at NED ") and "control.max_start_offset_m" in r["result"], r
    assert r["ticks"] == 0 and not r["success"] and r["setpoints_lost"] == 0


def test_rigid_body_truth_flies_through_the_python_objects(tmp_path):
    """truth_model: rigid_body (no kernel): a whole flight, fast == slow, and another draw is the
    paper truth (the kernel)."""
    text = SHORT.replace("  motor_time_constant_s: {uniform: [0.0, 0.03]}\n", "  truth_model: rigid_body\n")
    c = campaign_from_text(text, "rb.yaml")
    a = fly_flight(c, 1, 0)
    assert a["truth_model"] == "rigid_body" and a["result"] == "completed" and a["success"], a
    assert _strip(fly_flight(c, 1, 0, fast=False)) == _strip(a)
    from offboard.campaign.flight import truth_config
    assert not DirectSim(truth_config(c, 1)[0]).fast


HEAVY = f"""\
name: heavy
flights: 1
seed: 5
missions: {CFG / 'missions' / 'circle.yaml'}
controllers:
  - {{name: rates, interface: attitude_rate}}
  - {{name: act, interface: actuator}}
parameters:
  mass_kg: 1.2
  thrust_scale: 0.9
success: {{rmse_from_s: 5.0}}
"""


def _estimation(c, on: bool):
    return dataclasses.replace(c, controllers=tuple(
        dataclasses.replace(s, ctrl=s.ctrl.with_(estimation=s.ctrl.estimation.with_(enabled=on))) for s in c.controllers))


def test_campaigns_fly_the_controller_file_as_given(tmp_path):
    """No estimation override: the shipped controller.yaml flies with its estimator, a file that
    turns it off flies without."""
    from offboard.campaign.spec import load_campaign
    c = load_campaign(CFG / "campaigns" / "robustness.yaml")
    assert c.controllers[0].ctrl.estimation.enabled
    off = tmp_path / "controller.yaml"
    off.write_text((CFG / "controller.yaml").read_text().replace("  enabled: true ", "  enabled: false"))
    c = campaign_from_text(HEAVY.replace("{name: rates, interface: attitude_rate}",
                                         f"{{name: rates, interface: attitude_rate, controller: {off}}}"), "h.yaml")
    assert not c.controllers[0].ctrl.estimation.enabled and c.controllers[1].ctrl.estimation.enabled


@pytest.mark.parametrize("j", [0, 1])
def test_estimation_learns_the_thrust_scale_of_a_heavier_weaker_truth(j):
    """Mass 1.2 kg (model 1.0) and rotors at 0.9 of their nominal thrust: the truth's thrust scale is
    0.9 / 1.2 = 0.75. The daemon's prior from MPC_THR_HOVER (which knows the mass, not the weak
    rotors) is 0.833; the estimator, fed as the daemon feeds it, ends at 0.75 and the circle is
    flown within millimetres, against 0.3 m with estimation off."""
    c = campaign_from_text(HEAVY, "h.yaml")
    on = fly_flight(c, 0, j, record=True)
    off = fly_flight(_estimation(c, False), 0, j)
    assert on["result"] == off["result"] == "completed"
    assert any("thrust scale prior 0.833" in text for _, text in on["_events"]), on["_events"]
    assert on["est_thrust_scale"] == pytest.approx(0.75, abs=0.005), on["_estimates"]
    assert on["_estimates"]["samples"] >= 0.9 * on["ticks"] and on["_estimates"]["rejected"] == 0   # fused
    assert on["rmse_pos_m"] < 0.01 and off["rmse_pos_m"] > 0.2, (on["rmse_pos_m"], off["rmse_pos_m"])
    assert off["est_thrust_scale"] is None


def test_a_fresh_mpc_flies_as_a_warmed_up_one(monkeypatch):
    """Direct mode skips the daemon's MPC.warm_up (it compiles, then resets): the rows must not change."""
    from offboard.control.mpc import MPC
    c = campaign_from_text(SHORT, "short.yaml")
    warm = MPC.warm_up
    calls = []

    def counted(self):
        calls.append(1)
        warm(self)
    monkeypatch.setattr(MPC, "warm_up", counted)
    base = [_strip(fly_flight(c, 1, j)) for j in (0, 1)]
    import offboard.campaign.direct as direct
    real = direct.fly_direct

    def warmed(*a, mpc_factory=None, **k):
        def factory(r):
            m = mpc_factory(r)
            m.warm_up()
            return m
        return real(*a, mpc_factory=factory, **k)
    monkeypatch.setattr(direct, "fly_direct", warmed)
    n0 = len(calls)
    assert [_strip(fly_flight(c, 1, j)) for j in (0, 1)] == base
    assert len(calls) == n0 + 2


def test_fast_rate_lag_scores_like_the_identifier():
    """FastRateLag against RateLagIdentifier on jittered ticks with dropped commands: the same
    scores, the same lag, bit for bit."""
    from offboard.campaign.fastpath import FastRateLag
    from offboard.control.rate_lag import RateLagConfig, RateLagIdentifier
    rng = np.random.default_rng(9)
    cfg = RateLagConfig(average_time_s=0.5)
    a, b = RateLagIdentifier(cfg), FastRateLag(cfg)
    t = 0.0
    lags = set()
    hist = []   # (t, command): each axis measures the command of its own lag ago (20, 40, 60 ms)
    for k in range(3000):
        t += rng.uniform(0.005, 0.03)
        cmd = rng.normal(size=3)
        hist.append((t, cmd))
        meas = rng.normal(scale=0.1, size=3)
        for ax, lag in enumerate((0.02, 0.04, 0.06)):
            meas[ax] += next((c[ax] for tc, c in reversed(hist) if tc <= t - lag), 0.0)
        for o in (a, b):
            o.update(t, meas)
            o.record(t, cmd)
            if k % 17 == 0:
                o.discard_last()
        assert np.array_equal(a._J, b._J) and a.lag_s == b.lag_s and a.samples == b.samples
        lags.add(tuple(a.lag_s))
        if k == 1500:
            a.reset()
            b.reset()
    assert len(lags) > 2 and a.samples > 1000
    assert all(lag is not None for lag in a.lag_s) and len(set(a.lag_s)) == 3, a.lag_s   # one per axis


def test_refly_in_direct_mode_writes_a_run_folder_the_daemon_tools_read(tmp_path):
    """`offboard campaign FILE --fly I --mode direct` (the replay.txt line of a direct campaign):
    a run folder whose samples.csv has every column of the daemon's log (what a direct flight does not
    trace, the estimator's, as NaN) and reads back with runlog.load_samples. Before, the writer stopped
    with KeyError 'est_fx_n' after the flight, leaving no summary."""
    import json
    import subprocess
    import sys

    from offboard.runlog import COLUMNS, load_samples
    out = tmp_path / "fly1"
    p = subprocess.run([sys.executable, "-m", "offboard.cli", "campaign",
                        str(default_config_dir() / "campaigns" / "smoke.yaml"), "--fly", "1", "--mode", "direct",
                        "--out", str(out), "--no-plots", "--json"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    row = json.loads(p.stdout)
    assert row["flight"] == 1 and row["run_dir"] == str(out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "direct"
    header = (out / "samples.csv").read_text().splitlines()[0].split(",")
    assert header[:len(COLUMNS)] == list(COLUMNS)
    d = load_samples(out / "samples.csv")
    assert len(d["t_mission_s"]) > 50 and np.all(np.isnan(d["est_fx_n"]))
    assert np.all(np.isfinite(d["x2"]))
