"""Packet loss in lockstep: a loopback relay between the daemon and sim-bridge that loses control
datagrams the way a radio would, without stalling lockstep time.

    sim-bridge (listen S) --telemetry--> relay V (the bridge's --target-port) --> relay P --> daemon (udpin D)
    daemon --setpoints--> relay P --> relay V --> sim-bridge S

In lockstep the bridge advances only on a setpoint, so a dropped datagram alone would freeze time.
At most ``max_consecutive_states`` state samples in a row are lost (3 at 10 Hz): the daemon refuses
telemetry whose time leaps more than 0.5 s ahead of its own clock, and a longer outage is a link
cut, not packet loss (tests/test_reliability_link.py covers cuts).
Instead, while the vehicle is armed in OFFBOARD (the mission; in direct mode losses start at the
same point), each ODOMETRY is lost with probability p (the daemon misses that tick) and,
independently, each setpoint (the vehicle keeps the previous one); either way the relay asks the
bridge to advance one control period (MAV_CMD_USER_1, the bridge's lockstep advance) and swallows
that command's ACK. That is the physics of a lost packet: the vehicle flies on its last setpoint for
one more period. Draws come from the flight's own generator (docs/campaigns.md). A step's messages
come in one datagram, its end's ODOMETRY last (states sent inside a step longer than their interval
before it): that ODOMETRY decides, and a lost step loses every ODOMETRY of it, as in direct mode.
"""
from __future__ import annotations

import math
import select
import socket
import threading

from offboard.link import px4
from offboard.link.mavlink import mavlink
from offboard.link.ports import free_udp_port

SETPOINTS = {mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET,
             mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED}
ADVANCE = mavlink.MAV_CMD_USER_1


class LockstepLossProxy:
    """Bind before the bridge starts sending: ``LockstepLossProxy(bridge_port, bridge_target_port, p, rng)``."""

    def __init__(self, bridge_port: int, bridge_target_port: int, loss: float, rng, max_consecutive_states: int = 3):
        self.loss = float(loss)
        self.max_consecutive_states = int(max_consecutive_states)
        self._consecutive = 0
        self._last_odo_usec = -1
        self._dropped_usec = -1
        self.rng = rng
        self.bridge = ("127.0.0.1", bridge_port)
        self.vside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vside.bind(("127.0.0.1", bridge_target_port))
        self.dside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.dside.bind(("127.0.0.1", 0))
        self.daemon_port = free_udp_port()
        self.daemon = ("127.0.0.1", self.daemon_port)
        for s in (self.vside, self.dside):
            s.setblocking(False)
        self._rx_v = mavlink.MAVLink(None)
        self._rx_d = mavlink.MAVLink(None)
        self._rx_v.robust_parsing = self._rx_d.robust_parsing = True
        self._tx = mavlink.MAVLink(None, srcSystem=1, srcComponent=190)
        self.lossy = False
        self.pending_acks = 0
        self.lost_up = 0
        self.lost_down = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="lossproxy", daemon=True)

    @property
    def connect_url(self) -> str:
        return f"udpin:127.0.0.1:{self.daemon_port}"

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        for s in (self.vside, self.dside):
            s.close()

    def _advance(self) -> None:
        msg = self._tx.command_long_encode(1, 1, ADVANCE, 0, math.nan, 0, 0, 0, 0, 0, 0)
        self.pending_acks += 1
        self.vside.sendto(msg.pack(self._tx), self.bridge)

    def _lose(self) -> bool:
        return self.lossy and self.loss > 0.0 and self.rng.random() < self.loss

    def _from_bridge(self, data: bytes) -> None:
        msgs = self._rx_v.parse_buffer(data) or []
        odo = [m for m in msgs if m.get_msgId() == mavlink.MAVLINK_MSG_ID_ODOMETRY]
        step_end = odo[-1] if odo else None
        lost_step = False
        swallowed = set()
        for m in msgs:
            mid = m.get_msgId()
            if mid == mavlink.MAVLINK_MSG_ID_HEARTBEAT and m.get_srcComponent() == 1:
                self.lossy = (m.custom_mode == px4.OFFBOARD and bool(m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED))
            elif mid == mavlink.MAVLINK_MSG_ID_COMMAND_ACK and m.command == ADVANCE and self.pending_acks > 0:
                self.pending_acks -= 1
                swallowed.add(id(m))
            elif m is not step_end:
                continue   # a state sent inside a step shares the fate of the step's end (below)
            elif m.time_usec == self._dropped_usec:
                lost_step = True   # the bridge re-sends a step's streams after a command: a lost state stays lost
            elif m.time_usec > self._last_odo_usec:
                # a new step's state (re-sent ones pass: the daemon ignores them anyway)
                self._last_odo_usec = m.time_usec
                if self._consecutive < self.max_consecutive_states and self._lose():
                    self._consecutive += 1
                    self.lost_down += 1
                    self._dropped_usec = m.time_usec
                    lost_step = True
                    self._advance()
                else:
                    self._consecutive = 0
        if not lost_step and not swallowed:
            self.dside.sendto(data, self.daemon)
            return
        # forward the rest of the datagram: a lost step loses its states (ODOMETRY), not the other streams
        keep = [m.get_msgbuf() for m in msgs if id(m) not in swallowed
                and not (lost_step and m.get_msgId() == mavlink.MAVLINK_MSG_ID_ODOMETRY)]
        if keep:
            self.dside.sendto(b"".join(keep), self.daemon)

    def _from_daemon(self, data: bytes) -> None:
        msgs = self._rx_d.parse_buffer(data) or []
        if any(m.get_msgId() in SETPOINTS for m in msgs) and self._lose():
            self.lost_up += 1
            self._advance()
            return
        self.vside.sendto(data, self.bridge)

    def _run(self) -> None:
        socks = [self.vside, self.dside]
        while not self._stop.is_set():
            try:
                readable, _, _ = select.select(socks, [], [], 0.05)
            except (OSError, ValueError):
                return
            for s in readable:
                for _ in range(256):
                    try:
                        data, _addr = s.recvfrom(65535)
                    except (BlockingIOError, OSError):
                        break
                    try:
                        if s is self.vside:
                            self._from_bridge(data)
                        else:
                            self._from_daemon(data)
                    except OSError:
                        pass
                    except Exception:  # noqa: BLE001 - a frame the parser refuses: pass it on untouched
                        try:
                            (self.dside.sendto(data, self.daemon) if s is self.vside
                             else self.vside.sendto(data, self.bridge))
                        except OSError:
                            pass


__all__ = ["LockstepLossProxy"]
