"""Preflight over the link: reads what the gates of ``offboard/preflight.py`` judge and acts on
their findings (refuse, warn, log). ``result`` is summary.json's ``preflight`` object."""
from __future__ import annotations

import logging
import math

from pymavlink.dialects.v20 import common as mavlink

from offboard import preflight as pf
from offboard.flight.errors import FlightAborted, PreflightRefused
from offboard.flight.start import check_mission_start
from offboard.link import px4
from offboard.link.connection import LinkClosed, LinkError
from offboard.model import frames

SHORT_READ = dict(timeout_s=0.5, retries=2)  # parameters a vehicle may not serve


class VehiclePreflight:
    """``keep_alive``: called while waiting for answers (the idle setpoint stream); ``event``."""

    def __init__(self, link, cfg, params, guard, estimator, start_ned_m, keep_alive, event):
        self.link, self.cfg, self.params, self.guard = link, cfg, params, guard
        self.estimator = estimator
        self.start_ned_m = start_ned_m
        self.keep_alive = keep_alive
        self.event = event
        # hover_thrust_prior: PX4's MPC_THR_HOVER for a thrust estimator's prior, None when not served
        self.result: dict = {"refused": None, "findings": []}
        self.loss_t_s = 1.0  # COM_OF_LOSS_T (PX4's default until read)

    def run(self) -> None:
        link = self.link
        try:
            link.wait_vehicle(self.cfg.connect_timeout_s)
        except LinkError as exc:
            raise FlightAborted(f"no vehicle: {exc}") from exc
        self.event(f"vehicle {link.vehicle_sysid}/{link.vehicle_compid} on {link.url}: mode {link.tel.mode}, "
                   f"{'armed' if link.tel.armed else 'disarmed'}")
        self.vehicle_gates()  # AUTOPILOT_VERSION first: the interface, then vehicle type and forwarding
        if not self.cfg.lockstep:  # a lockstep vehicle sends state after every step anyway
            link.request_interval(mavlink.MAVLINK_MSG_ID_ODOMETRY, max(50.0, 2.0 * self.cfg.rate_hz))
            link.request_interval(mavlink.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 2.0)
        check_mission_start(link.tel.x, self.start_ned_m, self.cfg.max_start_offset_m)
        if not self.guard.fence.contains_ned(frames.world_paper_to_ned(link.tel.x[0:3]),
                                             self.cfg.guard.geofence_margin_m):
            raise FlightAborted(f"vehicle outside the geofence before take-off ({self.guard.fence.describe()})")
        self.parameter_gates()

    def parameter_gates(self) -> None:
        """The gates on the vehicle's parameters (after the start checks): COM_OF_LOSS_T /
        COM_OBL_RC_ACT, GF_ACTION, the rotor geometry, MPC_THR_HOVER."""
        problems = self._offboard_loss()
        self.link.raise_if_closed()  # a read that failed on a closed link is not a parameter problem
        problems += self._gf_action()
        self._geometry()
        problems += self._hover_thrust()
        for p in problems:
            if self.cfg.unsafe_params == "refuse":
                self._refuse(f"{p} (preflight.unsafe_params: refuse)")
            self.event(f"preflight warning: {p}", logging.WARNING)

    def _read(self, name: str) -> float:
        return self.link.read_param(name, keep_alive=self.keep_alive)

    def _read_short(self, name: str) -> float:
        return self.link.read_param(name, **SHORT_READ, keep_alive=self.keep_alive)

    def _refuse(self, line: str):
        self.result["refused"] = line
        raise PreflightRefused(line)

    def _findings(self, findings) -> list[str]:
        """Refuse at once, log info, warn; the "unsafe" ones are returned (refused or warned per
        preflight.unsafe_params)."""
        unsafe = []
        for f in findings:
            if f.severity == "refuse":
                self._refuse(f.text)
            elif f.severity == "unsafe":
                unsafe.append(f.text)
                self.result["findings"].append(f.text)
            elif f.severity == "warn":
                self.result["findings"].append(f.text)
                self.event(f"preflight warning: {f.text}", logging.WARNING)
            else:
                self.event(f.text)
        return unsafe

    def vehicle_gates(self) -> None:
        """AUTOPILOT_VERSION (the interface), HEARTBEAT.type, MAV_FWDEXTSP."""
        link = self.link
        try:
            sw = link.read_autopilot_version(timeout_s=0.5, retries=3, keep_alive=self.keep_alive)
        except LinkError:
            sw = None
        if sw is not None:
            version, _ = px4.decode_flight_sw_version(sw)
            self.result.update(px4_version=px4.version_text(version), flight_sw_version=sw)
        self._findings(pf.check_interface_version(sw, self.cfg.interface))
        self.result["mav_type"] = link.tel.mav_type
        self._findings(pf.check_vehicle_type(link.tel.mav_type))
        self._findings(pf.check_setpoint_forwarding(self._read_short, self.cfg.interface))

    def _offboard_loss(self) -> list[str]:
        fs = pf.check_offboard_loss(self._read)
        if fs.loss_t_s is not None and math.isfinite(fs.loss_t_s) and fs.loss_t_s > 0:
            self.loss_t_s = fs.loss_t_s
        self.result.update(COM_OF_LOSS_T=fs.loss_t_s, COM_OBL_RC_ACT=fs.action)
        return self._findings(fs.findings)

    def _gf_action(self) -> list[str]:
        """PX4's own geofence, in addition to ours; a vehicle without the parameter has none."""
        try:
            gf = int(round(self._read_short("GF_ACTION")))
        except LinkClosed:
            raise
        except LinkError:
            self.event("GF_ACTION not served by the vehicle: only the daemon's geofence applies")
            return []
        self.event(f"GF_ACTION = {gf}")
        return ["GF_ACTION = 0: the vehicle's own geofence takes no action"] if gf == 0 else []

    def _geometry(self) -> None:
        """PX4's CA_ROTOR* against vehicle.yaml's rotor table."""
        res = pf.check_geometry(self._read_short, self.params, self.cfg.geometry_tolerance_m)
        if res.missing is not None:
            self.event(f"rotor geometry not checked: {res.missing}", logging.WARNING)
            return
        if not res.problems:
            self.event(f"rotor geometry matches vehicle.yaml ({self.params.rotors.layout}, "
                       f"{len(self.params.rotors.rotors)} rotors)")
        for p in res.problems:
            if self.cfg.geometry == "refuse":
                self._refuse(f"rotor geometry: {p} (preflight.geometry: refuse)")
            self.event(f"preflight warning: rotor geometry: {p}", logging.WARNING)

    def _hover_thrust(self) -> list[str]:
        ht = pf.check_hover_thrust(self._read_short, self.params)
        self.result.update(MPC_THR_HOVER=ht.px4_hover_01, model_hover_thrust=round(ht.model_hover_01, 6),
                           hover_thrust_prior=ht.px4_hover_01)
        problems = self._findings(ht.findings)
        est = self.estimator
        if est is not None and ht.px4_hover_01 is not None and math.isfinite(ht.px4_hover_01) \
                and ht.px4_hover_01 > 0.0:
            # the vehicle's hover thrust is the thrust scale's best guess before any flight: the
            # model hovers at model_hover_01, the vehicle at MPC_THR_HOVER; from the ground the MPC
            # otherwise takes off with s = 1 (41 % too much thrust under config/sim_mismatch.yaml)
            # and tilts further than the rotors can carry
            s0 = est.set_thrust_scale_prior(ht.model_hover_01 / ht.px4_hover_01)
            self.result["thrust_scale_prior"] = round(s0, 6)
            self.event(f"thrust scale prior {s0:.3f} (model hover thrust {ht.model_hover_01:.3f} / "
                       f"MPC_THR_HOVER {ht.px4_hover_01:.3f})")
        return problems
