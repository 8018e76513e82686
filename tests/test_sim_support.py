"""Helpers for the sim_bridge tests (no tests here): free ports, the bridge as a real subprocess,
and a pymavlink client on 127.0.0.1 with bounded waits."""
from __future__ import annotations

import math
import socket
import subprocess
import sys
import time
from pathlib import Path

from offboard.link import px4
from offboard.link.mavlink import mavlink  # sets MAVLINK20 before mavutil is imported
from offboard.link.ports import free_udp_port  # noqa: F401 (the sim tests import it from here)
from offboard.model.mixer import hover_thrust_normalized
from offboard.model.params import VehicleParams
from pymavlink import mavutil  # after offboard.link.mavlink

ROOT = Path(__file__).resolve().parents[1]

OFFBOARD, HOLD, LAND, TAKEOFF, RTL, POSCTL = px4.OFFBOARD, px4.HOLD, px4.LAND, px4.TAKEOFF, px4.RTL, px4.POSCTL
HOVER_THRUST_01 = hover_thrust_normalized(VehicleParams.load())  # config/vehicle.yaml, the default truth
PX4_1_13 = ("--px4-version", "1.13.3")  # a vehicle that still accepts SET_ACTUATOR_CONTROL_TARGET


def sim_yaml(tmp_path: Path, **sections) -> str:
    """config/sim.yaml with some sections updated (merged one level deep); returns the new file."""
    import yaml
    from sim_bridge.config import SimConfig
    d = yaml.safe_load(open(SimConfig.load().source))
    for name, values in sections.items():
        d.setdefault(name, {})
        for k, v in values.items():
            if isinstance(v, dict):
                d[name].setdefault(k, {}).update(v)
            else:
                d[name][k] = v
    f = Path(tmp_path) / "sim.yaml"
    f.write_text(yaml.safe_dump(d))
    return str(f)


class BridgeProcess:
    """`python -m sim_bridge` on free loopback ports; always killed on exit."""

    def __init__(self, *extra: str, tmp_path: Path | None = None):
        self.listen_port = free_udp_port()
        self.target_port = free_udp_port()
        self.extra = list(extra)
        self.log_path = (tmp_path or Path("/tmp")) / f"sim_bridge_{self.listen_port}.log"
        self.proc = None

    def __enter__(self):
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sim_bridge", "--listen-port", str(self.listen_port),
             "--target-port", str(self.target_port), *self.extra],
            stdout=self._log, stderr=subprocess.STDOUT, cwd=ROOT)
        return self

    def log_text(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def stop(self, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        return self.proc.returncode

    def __exit__(self, *exc):
        self.stop()
        self._log.close()

    def client(self, sysid: int = 255) -> "Client":
        return Client(self.target_port, self.listen_port, sysid)


class Client:
    """pymavlink client that listens where the bridge sends and replies to the bridge's port."""

    def __init__(self, listen_port: int, bridge_port: int, sysid: int = 255):
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{listen_port}", source_system=sysid,
                                               source_component=191, dialect="common")
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.bridge_addr = ("127.0.0.1", bridge_port)
        self.mav = self.conn.mav
        self.last = {}
        self.texts: list[str] = []  # every STATUSTEXT seen, in order
        self._since_ack: list = []

    def close(self):
        self.conn.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def send(self, msg) -> None:
        self.conn.port.sendto(msg.pack(self.mav), self.bridge_addr)

    def send_raw(self, data: bytes) -> None:
        self.conn.port.sendto(data, self.bridge_addr)

    def recv(self, types=None, timeout_s: float = 5.0, cond=None, keep=None):
        """Next message of the given type(s) (satisfying cond) or None after timeout_s; the messages
        passed over on the way are appended to ``keep`` (a list) when given."""
        if isinstance(types, str):
            types = [types]
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None:
                continue
            t = m.get_type()
            self.last[t] = m
            if t == "STATUSTEXT":
                self.texts.append(m.text)
            if (types is None or t in types) and (cond is None or cond(m)):
                return m
            if keep is not None:
                keep.append(m)

    def wait_heartbeat(self, timeout_s: float = 10.0, cond=None):
        m = self.recv("HEARTBEAT", timeout_s, cond=lambda h: h.get_srcComponent() == 1 and (cond is None or cond(h)))
        assert m is not None, "no HEARTBEAT from the bridge"
        return m

    def command(self, cmd: int, *params: float, timeout_s: float = 5.0, target=(1, 1)):
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.mav.command_long_encode(target[0], target[1], cmd, 0, *p))
        self._since_ack = []
        ack = self.recv("COMMAND_ACK", timeout_s, cond=lambda a: a.command == cmd, keep=self._since_ack)
        assert ack is not None, f"no COMMAND_ACK for command {cmd}"
        return ack.result

    def set_mode(self, custom_mode: int) -> int:
        main, sub = px4.decode_custom_mode(custom_mode)
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, 1.0, float(main), float(sub))

    def arm(self, arm: bool = True, force: bool = False) -> int:
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if arm else 0.0, 21196.0 if force else 0.0)

    def rates(self, thrust: float, rates_frd=(0.0, 0.0, 0.0), target=(1, 1)) -> None:
        self.send(self.mav.set_attitude_target_encode(0, target[0], target[1], 128, [0.0, 0.0, 0.0, 0.0],
                                                      rates_frd[0], rates_frd[1], rates_frd[2], thrust))

    def step(self, seconds: float | None = None, timeout_s: float = 5.0) -> list:
        """Lockstep: advance the bridge by ``seconds`` (MAV_CMD_USER_1; None = one lockstep step) and
        return every message up to and including the step's ODOMETRY (sent last, ``seconds`` later; the
        ODOMETRY that falls due inside a step longer than its interval is passed over and returned)."""
        return self.after_step(lambda: self.command(31010, math.nan if seconds is None else seconds), timeout_s,
                               seconds)

    def after_step(self, drive, timeout_s: float = 5.0, seconds: float | None = None) -> list:
        """Run ``drive()`` (a setpoint or an advance) and collect messages until the next, newer ODOMETRY
        (with ``seconds``: the one that ends the step, that much newer than the last one seen)."""
        t_last = self.last["ODOMETRY"].time_usec if "ODOMETRY" in self.last else -1
        if seconds is not None and t_last >= 0:
            t_last += int(round(seconds * 1e6)) - 101  # a step's end is exact to the microsecond
        self._since_ack = []
        drive()
        out = list(self._since_ack)  # passed over while a command waited for its ACK
        deadline = time.monotonic() + timeout_s
        while True:
            m = self.recv(None, deadline - time.monotonic())
            assert m is not None, "no ODOMETRY after the lockstep step"
            out.append(m)
            if m.get_type() == "ODOMETRY" and m.time_usec > t_last:
                return out

    def actuator(self, controls4, target=(1, 1)) -> None:
        self.send(self.mav.set_actuator_control_target_encode(0, 0, target[0], target[1],
                                                              list(controls4) + [0.0] * 4))
