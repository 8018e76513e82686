"""`sim-bridge bench [--json] [--config FILE]`: CPU use in real time, lockstep speed of a 60 s
closed-loop flight, and the truth's physics steps per second in process (no sockets).

The lockstep client is deliberately minimal (pymavlink, one ODOMETRY in -> one setpoint out): an
altitude/attitude PD on the attitude-rate interface, or the same through the actuator interface.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import socket
import subprocess
import sys
import time

from offboard.link.ports import free_udp_port
from offboard.model import frames
from offboard.model.mixer import hover_thrust_normalized
from sim_bridge.config import SimConfig
from sim_bridge.mavlink import mavlink


class LockstepPilot:
    """Minimal lockstep client: wait for ODOMETRY, answer one setpoint, repeat."""

    def __init__(self, listen_port: int, bridge_port: int, timeout_s: float = 5.0, hover_thrust_01: float | None = None):
        """hover_thrust_01: the vehicle's hover thrust (0-1); None = that of config/sim.yaml's truth."""
        if hover_thrust_01 is None:
            hover_thrust_01 = hover_thrust_normalized(SimConfig.load().vehicle)
        self.hover_thrust_01 = hover_thrust_01
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", listen_port))
        self.sock.settimeout(timeout_s)
        self.bridge = ("127.0.0.1", bridge_port)
        self.mav = mavlink.MAVLink(None, srcSystem=255, srcComponent=191)
        self.mav.robust_parsing = True
        self.acks: dict[int, int] = {}
        self.heartbeat = None
        self.last_time_us = -1
        self._step_odo = []                 # the ODOMETRY of the datagram last read (a step's)
        self.inside = []                    # ODOMETRY sent inside the step wait_odometry returned

    def close(self) -> None:
        self.sock.close()

    def _read(self) -> list:
        """One datagram's messages (raises socket.timeout); its ODOMETRY are kept as one step's."""
        data, _ = self.sock.recvfrom(65535)
        msgs = self.mav.parse_buffer(data) or []
        odo = []
        for m in msgs:
            t = m.get_type()
            if t == "COMMAND_ACK":
                self.acks[m.command] = m.result
            elif t == "HEARTBEAT":
                self.heartbeat = m
            elif t == "ODOMETRY":
                odo.append(m)
        self._step_odo = odo     # only the datagram last read can hold the step a caller waits for
        return msgs

    def _pump(self, want: str):
        """Read datagrams until a message of type `want` arrives; raises socket.timeout."""
        while True:
            for m in self._read():
                if m.get_type() == want:
                    return m

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.bridge)

    def command(self, cmd: int, *p: float) -> int:
        p = list(p) + [0.0] * (7 - len(p))
        self.acks.pop(cmd, None)
        self.send(self.mav.command_long_encode(1, 1, cmd, 0, *p))
        while cmd not in self.acks:
            self._pump("COMMAND_ACK")
        return self.acks[cmd]

    def wait_odometry(self):
        """The next step's ODOMETRY: the last one of its datagram (idle re-sends of an older time are
        skipped); those the bridge sent inside the step are in ``inside``."""
        while True:
            while not self._step_odo:
                self._read()
            newer = [m for m in self._step_odo if m.time_usec > self.last_time_us]
            self._step_odo = []
            if newer:
                self.inside = newer[:-1]
                self.last_time_us = newer[-1].time_usec
                return newer[-1]

    def setpoint(self, odo, z_sp_ned: float, interface: str) -> None:
        roll, pitch, _ = frames.euler_from_quat(odo.q)
        vz = _vz_ned(odo)
        thrust = self.hover_thrust_01 * (1.0 + 0.25 * (odo.z - z_sp_ned) + 0.35 * vz)
        thrust = min(max(thrust, 0.1), 0.9)
        rr, pr, yr = -4.0 * roll - 0.5 * odo.rollspeed, -4.0 * pitch - 0.5 * odo.pitchspeed, -odo.yawspeed
        if interface == "rates":
            self.send(self.mav.set_attitude_target_encode(0, 1, 1, 128, [0.0] * 4, rr, pr, yr, thrust))
        else:
            self.send(self.mav.set_actuator_control_target_encode(
                0, 0, 1, 1, [0.02 * rr, 0.02 * pr, 0.02 * yr, thrust, 0.0, 0.0, 0.0, 0.0]))


def _vz_ned(odo) -> float:
    """World-down velocity from ODOMETRY: vz itself when the child frame is LOCAL_NED (PX4 v1.14+),
    else rotated from a body-FRD velocity (v1.13)."""
    if odo.child_frame_id == mavlink.MAV_FRAME_LOCAL_NED:
        return odo.vz
    euler = frames.euler_from_quat(odo.q)
    return float(frames.body_frd_to_world_ned(euler, (odo.vx, odo.vy, odo.vz))[2])


def fly(pilot: LockstepPilot, duration_s: float, interface: str = "rates", z_sp_ned: float = -3.0, odo=None,
        trim_streams: bool = False):
    """Closed-loop lockstep flight from the last ODOMETRY seen (`odo`, else wait for one);
    returns the ODOMETRY messages of the flight (one per step)."""
    odo = pilot.wait_odometry() if odo is None else odo
    if trim_streams:  # a client that only needs the step telemetry turns the rest off
        for name in ("ATTITUDE", "GLOBAL_POSITION_INT", "GPS_RAW_INT", "ALTITUDE", "BATTERY_STATUS", "SYS_STATUS",
                     "HIGHRES_IMU", "ESTIMATOR_STATUS"):
            pilot.command(mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, getattr(mavlink, f"MAVLINK_MSG_ID_{name}"), -1)
    for _ in range(10):  # prime the offboard gate (each setpoint advances one step)
        pilot.setpoint(odo, z_sp_ned, interface)
        odo = pilot.wait_odometry()
    if pilot.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) != 0:
        raise RuntimeError("OFFBOARD refused")
    if pilot.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) != 0:
        raise RuntimeError("arming refused")
    out = []
    t_end_us = odo.time_usec + int(duration_s * 1e6)
    while odo.time_usec < t_end_us:
        pilot.setpoint(odo, z_sp_ned, interface)
        odo = pilot.wait_odometry()
        out.append(odo)
    return out


def bench_physics(config: str | None, seconds: float) -> dict:
    """Physics steps/s in process: the bridge's ``advance`` (autopilot + truth + battery per step)
    while AUTO.TAKEOFF / Hold flies the vehicle, no telemetry or sockets."""
    from dataclasses import replace
    from sim_bridge.endpoint import SimBridge
    cfg = SimConfig.load(config)
    cfg = cfg.with_changes(link=replace(cfg.link, listen_port=0, target_port=free_udp_port()))
    with SimBridge(cfg) as br:
        br.autopilot.command_arm(True, False, 0.0)
        br.autopilot.command_takeoff(float("nan"), 0.0)
        br.advance(int(cfg.physics.rate_hz))  # lift-off, caches warm
        n = int(seconds * cfg.physics.rate_hz)
        w0 = time.perf_counter()
        br.advance(n)
        wall = time.perf_counter() - w0
        z = float(br.vehicle.x[2])
    return {"model": cfg.physics.model, "rate_hz": cfg.physics.rate_hz, "steps": n,
            "steps_per_s": round(n / wall), "real_time_x": round(n / cfg.physics.rate_hz / wall, 1),
            "final_z_m": round(z, 3)}


def _start_bridge(listen: int, target: int, *extra: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "sim_bridge", "--listen-port", str(listen),
                             "--target-port", str(target), "--log-level", "WARNING", *extra])


def _stop(proc: subprocess.Popen) -> None:
    proc.terminate()
    try:
        proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(5)


def bench_lockstep(duration_s: float, interface: str, step_s: float, trim_streams: bool = False,
                   config: str | None = None) -> dict:
    listen, target = free_udp_port(), free_udp_port()
    pilot = LockstepPilot(target, listen, timeout_s=10.0,
                          hover_thrust_01=hover_thrust_normalized(SimConfig.load(config).vehicle))
    extra = ("--config", config) if config else ()
    # the actuator interface exists only on PX4 <= 1.13: the vehicle announces 1.13.3 for it
    version = ("--px4-version", "1.13.3") if interface == "actuator" else ()
    proc = _start_bridge(listen, target, "--lockstep", "--lockstep-step", str(step_s), *extra, *version)
    try:
        odo = pilot.wait_odometry()  # bridge up: step telemetry at t = 0
        w0 = time.perf_counter()
        out = fly(pilot, duration_s, interface, odo=odo, trim_streams=trim_streams)
        wall = time.perf_counter() - w0
    finally:
        _stop(proc)
        pilot.close()
    sim = (out[-1].time_usec - out[0].time_usec) / 1e6
    return {"interface": interface, "step_s": step_s, "trimmed_streams": trim_streams, "sim_s": round(sim, 3), "wall_s": round(wall, 3),
            "speed_x": round(sim / wall, 1), "final_z_ned_m": round(out[-1].z, 3)}


def bench_realtime(seconds: float, config: str | None = None) -> dict:
    listen, target = free_udp_port(), free_udp_port()
    proc = _start_bridge(listen, target, *(("--config", config) if config else ()))
    try:
        time.sleep(2.0)  # start-up and JIT cache load excluded
        t0 = _cpu_s(proc.pid)
        w0 = time.perf_counter()
        time.sleep(seconds)
        cpu = _cpu_s(proc.pid) - t0
        wall = time.perf_counter() - w0
    finally:
        _stop(proc)
    return {"seconds": round(wall, 2), "cpu_percent_of_one_core": round(100.0 * cpu / wall, 1)}


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="sim-bridge bench", description=__doc__)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--realtime-seconds", type=float, default=10.0)
    ap.add_argument("--flight-seconds", type=float, default=60.0)
    ap.add_argument("--step", type=float, default=0.02, help="lockstep control period (s)")
    ap.add_argument("--config", help="sim config for the lockstep flights and physics figures (default config/sim.yaml)")
    ap.add_argument("--physics-only", action="store_true", help="only the in-process physics steps/s")
    args = ap.parse_args(argv)
    res = {"physics": bench_physics(args.config, args.flight_seconds)}
    if not args.physics_only:
        c = args.config
        res.update({
            "realtime_default_rates": bench_realtime(args.realtime_seconds, c),
            "lockstep_rates": bench_lockstep(args.flight_seconds, "rates", args.step, config=c),
            "lockstep_actuator": bench_lockstep(args.flight_seconds, "actuator", args.step, config=c),
            "lockstep_rates_step_streams_only": bench_lockstep(args.flight_seconds, "rates", args.step, True, c),
            "lockstep_actuator_step_streams_only": bench_lockstep(args.flight_seconds, "actuator", args.step, True, c)})
    res["client_cpu_s"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_utime, 2)
    if args.json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k}: {v}")
    return 0
