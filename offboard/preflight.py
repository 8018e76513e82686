"""Preflight gates on what the vehicle says about itself (docs/deploy-px4.md "Preflight checklist").

Pure functions: each takes what was read (a value, or ``read_param(name) -> float`` that raises on a
parameter the vehicle does not serve) and returns findings, each one line naming the parameter or
message, the value seen and the fix. ``VehiclePreflight`` (offboard/flight/checks.py) calls them and acts:
  refuse  the flight cannot work as configured: always refused (exit 2)
  unsafe  refused with preflight.unsafe_params: refuse (the default), else warned
  warn    warned (an event in the summary), the flight goes on
  info    logged

Rotor geometry: PX4 (v1.14+, control allocator) describes a multirotor by CA_ROTOR_COUNT and per rotor n (from 0)
CA_ROTORn_PX / PY (m, body FRD), CA_ROTORn_KM (signed yaw-moment ratio, + counter-clockwise) and
CA_ROTORn_CT (thrust coefficient, N at full command): docs/px4-behaviour.md. The model's table is
vehicle.yaml's ``rotors:`` (``offboard.model.geometry``), in the same frame and numbering, so the
two compare entry by entry. Thrust coefficients compare as ratios to their mean (PX4's are absolute).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.link import px4
from offboard.model.mixer import hover_thrust_normalized
from offboard.model.params import VehicleParams


@dataclass(frozen=True)
class Finding:
    severity: str   # "refuse" | "unsafe" | "warn" | "info"
    text: str       # one line: parameter or message, value seen, fix


# ---------------------------------------------------------------- AUTOPILOT_VERSION and interface
def check_interface_version(flight_sw_version: int | None, interface: str) -> list[Finding]:
    """The actuator interface (SET_ACTUATOR_CONTROL_TARGET) is ignored by PX4 v1.14 and later."""
    if flight_sw_version is None:
        sev = "warn" if interface == "actuator" else "info"
        return [Finding(sev, "AUTOPILOT_VERSION not answered: PX4 version unknown"
                        + (" (PX4 v1.14+ ignores SET_ACTUATOR_CONTROL_TARGET: the actuator interface may do nothing)"
                           if interface == "actuator" else ""))]
    version, fw_type = px4.decode_flight_sw_version(flight_sw_version)
    seen = f"PX4 {px4.version_text(version)} (flight_sw_version 0x{flight_sw_version:08X})"
    if interface == "actuator" and px4.ignores_actuator_controls(version):
        return [Finding("refuse", f"AUTOPILOT_VERSION: {seen} ignores SET_ACTUATOR_CONTROL_TARGET (removed in "
                        "v1.14): fly control.interface: attitude_rate (--interface attitude_rate), or use PX4 <= 1.13")]
    return [Finding("info", f"AUTOPILOT_VERSION: {seen}, interface {interface}")]


def check_setpoint_forwarding(read_param, interface: str) -> list[Finding]:
    """MAV_FWDEXTSP must be 1, or PX4 drops every setpoint of the interface whole (and the guard's hover
    command on it): SET_ATTITUDE_TARGET (attitude_rate) and, up to v1.13, SET_ACTUATOR_CONTROL_TARGET
    (actuator)."""
    message = "SET_ACTUATOR_CONTROL_TARGET" if interface == "actuator" else "SET_ATTITUDE_TARGET"
    try:
        value = int(round(float(read_param("MAV_FWDEXTSP"))))
    except Exception as exc:  # not served: cannot check
        return [Finding("warn", f"MAV_FWDEXTSP not read ({exc}): cannot check that {message} is used")]
    if value != 1:
        return [Finding("refuse", f"MAV_FWDEXTSP = {value}: PX4 drops every {message} (interface {interface}): "
                        "set MAV_FWDEXTSP = 1")]
    return [Finding("info", "MAV_FWDEXTSP = 1")]


def check_vehicle_type(mav_type: int | None) -> list[Finding]:
    """HEARTBEAT.type (PX4's MAV_TYPE): PX4 applies the scalar thrust of SET_ATTITUDE_TARGET along -z
    body only for multicopter types; the MPC's model is a multicopter."""
    if mav_type is None:
        return [Finding("warn", "HEARTBEAT.type not seen: vehicle type unknown")]
    name = px4.mav_type_name(mav_type)
    if int(mav_type) not in px4.MULTICOPTER_MAV_TYPES:
        return [Finding("refuse", f"HEARTBEAT.type = {mav_type} ({name}) is not a multicopter: PX4 would not apply "
                        "the setpoints' thrust: set MAV_TYPE to the airframe's multicopter type (2 quadrotor) "
                        "and reboot")]
    return [Finding("info", f"HEARTBEAT.type = {mav_type} ({name})")]


# ---------------------------------------------------------------- offboard-loss failsafe
SAFE_OBL_ACTIONS = {4: "Land", 5: "Hold"}  # COM_OBL_RC_ACT values that work without RC
OBL_NAMES = {0: "Position", 1: "Altitude", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold", 6: "Terminate",
             7: "Disarm"}


@dataclass(frozen=True)
class FailsafeCheck:
    loss_t_s: float | None   # COM_OF_LOSS_T as read (None: not read)
    action: int | None       # COM_OBL_RC_ACT as read
    findings: list[Finding]


def check_offboard_loss(read_param, max_loss_t_s: float = 2.0) -> FailsafeCheck:
    """COM_OF_LOSS_T and COM_OBL_RC_ACT for a vehicle without RC: 0/1/2 need RC and end in Return
    (AUTO.RTL) like 3; 6/7 drop the vehicle; only 4 (Land) and 5 (Hold) are safe."""
    try:
        loss_t = float(read_param("COM_OF_LOSS_T"))
        act = int(round(float(read_param("COM_OBL_RC_ACT"))))
    except Exception as exc:
        return FailsafeCheck(None, None, [Finding("unsafe", f"COM_OF_LOSS_T / COM_OBL_RC_ACT not read ({exc}): "
                                                  "the offboard-loss failsafe is unknown")])
    out = [Finding("info", f"COM_OF_LOSS_T = {loss_t:.2f} s, COM_OBL_RC_ACT = {act}")]
    fix = "set COM_OBL_RC_ACT = 4 (Land) or 5 (Hold)"
    name = OBL_NAMES.get(act, "unknown")
    if act in (0, 1, 2):
        out.append(Finding("unsafe", f"COM_OBL_RC_ACT = {act} ({name}): without RC PX4 cannot fly it and returns home "
                           f"(AUTO.RTL, climbing to RTL_RETURN_ALT) on a lost link: {fix}"))
    elif act == 3:
        out.append(Finding("unsafe", f"COM_OBL_RC_ACT = 3 (Return): a lost link flies the vehicle home (AUTO.RTL, "
                           f"climbing to RTL_RETURN_ALT): {fix}"))
    elif act not in SAFE_OBL_ACTIONS:
        out.append(Finding("unsafe", f"COM_OBL_RC_ACT = {act} ({name}): a lost link stops the motors in the air: {fix}"))
    if loss_t > max_loss_t_s:
        out.append(Finding("unsafe", f"COM_OF_LOSS_T = {loss_t:.2f} s: a lost link goes unnoticed that long: set "
                           f"COM_OF_LOSS_T to 0.5-1.0 s (at most {max_loss_t_s:g})"))
    return FailsafeCheck(loss_t, act, out)


# ---------------------------------------------------------------- hover thrust
@dataclass(frozen=True)
class HoverThrustCheck:
    px4_hover_01: float | None   # MPC_THR_HOVER as read (the estimator's prior where one exists)
    model_hover_01: float        # the model's hover thrust in SET_ATTITUDE_TARGET units
    findings: list[Finding]


def model_hover_thrust(params: VehicleParams) -> float:
    """The collective thrust (0-1) the attitude_rate interface sends for hover (``mixer.hover_thrust_normalized``)."""
    return hover_thrust_normalized(params)


def check_hover_thrust(read_param, params: VehicleParams, rel_tol: float = 0.15) -> HoverThrustCheck:
    """MPC_THR_HOVER (PX4's hover thrust, 0-1) against the model's: beyond ``rel_tol`` the MPC's
    thrust would be biased (docs/px4-behaviour.md: normalized thrust is not a fixed fraction)."""
    model = model_hover_thrust(params)
    try:
        value = float(read_param("MPC_THR_HOVER"))
    except Exception as exc:
        return HoverThrustCheck(None, model, [Finding("warn", f"MPC_THR_HOVER not read ({exc}): the model's hover "
                                                      f"thrust {model:.3f} is not checked")])
    rel = abs(value - model) / model
    if not math.isfinite(value) or rel > rel_tol:
        return HoverThrustCheck(value, model, [Finding(
            "warn", f"MPC_THR_HOVER = {value:.3f}, the model's hover thrust = {model:.3f} ({rel * 100:.0f} % apart, "
                    f"limit {rel_tol * 100:.0f} %): identify mass_kg / thrust_coeff_n / u_max in vehicle.yaml (or the "
                    "thrust will be biased)")])
    return HoverThrustCheck(value, model, [Finding("info", f"MPC_THR_HOVER = {value:.3f}, the model's {model:.3f} "
                                                   f"({rel * 100:.1f} % apart)")])


@dataclass(frozen=True)
class GeometryCheck:
    problems: list[str]      # mismatches, each naming the parameter and both values
    read: dict[str, float]   # what the vehicle served
    missing: str | None      # why the check could not run (parameter not served), else None


def check_geometry(read_param, params: VehicleParams, position_tol_m: float = 0.02,
                   ct_rel_tol: float = 0.05) -> GeometryCheck:
    """``read_param(name) -> float`` raises on a parameter the vehicle does not serve."""
    read: dict[str, float] = {}

    def get(name: str) -> float:
        read[name] = float(read_param(name))
        return read[name]

    rotors = params.rotors.rotors
    try:
        count = int(round(get("CA_ROTOR_COUNT")))
    except Exception as exc:  # any failure to read: the vehicle has no control-allocation geometry
        return GeometryCheck([], read, f"CA_ROTOR_COUNT not read ({exc})")
    if count != len(rotors):
        return GeometryCheck([f"CA_ROTOR_COUNT = {count}, vehicle.yaml rotors: {len(rotors)} "
                              f"(layout {params.rotors.layout})"], read, None)
    problems = []
    cts = []
    try:
        for n, r in enumerate(rotors):
            px, py = get(f"CA_ROTOR{n}_PX"), get(f"CA_ROTOR{n}_PY")
            km = get(f"CA_ROTOR{n}_KM")
            cts.append(get(f"CA_ROTOR{n}_CT"))
            for axis, seen, want in (("PX", px, r.position_frd_m[0]), ("PY", py, r.position_frd_m[1])):
                if abs(seen - want) > position_tol_m:
                    problems.append(f"CA_ROTOR{n}_{axis} = {seen:.4f} m, vehicle.yaml rotor {n + 1}: {want:.4f} m "
                                    f"(tolerance {position_tol_m} m)")
            if km == 0.0 or math.copysign(1.0, km) != math.copysign(1.0, r.km_m):
                problems.append(f"CA_ROTOR{n}_KM = {km:+.4f}, vehicle.yaml rotor {n + 1}: km_m {r.km_m:+.4f} "
                                "(spin direction differs)")
    except Exception as exc:
        return GeometryCheck(problems, read, f"{exc}")
    mean_ct = sum(cts) / len(cts)
    mean_rel = sum(r.ct_rel for r in rotors) / len(rotors)
    if mean_ct > 0:
        for n, (ct, r) in enumerate(zip(cts, rotors)):
            a, b = ct / mean_ct, r.ct_rel / mean_rel
            if abs(a - b) > ct_rel_tol:
                problems.append(f"CA_ROTOR{n}_CT = {ct:.3f} ({a:.3f} of the mean), vehicle.yaml rotor {n + 1}: "
                                f"ct_rel {r.ct_rel:.3f} ({b:.3f} of the mean)")
    return GeometryCheck(problems, read, None)


__all__ = ["Finding", "FailsafeCheck", "GeometryCheck", "HoverThrustCheck", "SAFE_OBL_ACTIONS",
           "check_setpoint_forwarding", "check_geometry", "check_hover_thrust", "check_interface_version",
           "check_offboard_loss", "check_vehicle_type", "model_hover_thrust"]
