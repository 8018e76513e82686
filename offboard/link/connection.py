"""The MAVLink connection to one vehicle: transport by URL, peer lock, telemetry, commands, tlog.

URLs (as pymavlink's): ``udpin:HOST:PORT`` (listen; the first vehicle heartbeat locks the peer
address), ``udpout:HOST:PORT`` (send first), ``tcp:HOST:PORT``, ``serial:/dev/ttyUSB0:921600`` or a
bare device path (baud from ``baud``). MAVLink 2 from the first frame (MAVLINK20 is set before
pymavlink is imported). Only frames from the locked vehicle (sysid, compid and address) are used;
everything else is counted and dropped. Nothing here blocks except ``poll``/the wait helpers, which
take a timeout; all time comes from the injected ``clock``.

A TCP peer that closes the connection (or resets it) and a serial device that goes away make the link
``closed`` (the reason in words; ``peer_closed`` counted once): from then on ``poll`` and every wait
raise ``LinkClosed`` and nothing is sent. A UDP link has no connection to lose; errors from its socket
are counted (``rx_errors``, ``last_rx_error``).

Signing (optional, ``signing_key_file``): every outgoing frame is signed; incoming frames are parsed
by a key-less parser and checked by ``offboard.link.signing`` (not by pymavlink's own state machine);
with ``require_signed`` unsigned frames other than HEARTBEAT/RADIO_STATUS are dropped. Every drop
is counted as ``signing_<reason>`` in ``counts``.
"""
from __future__ import annotations

import errno
import math
import select
import socket
import time
from dataclasses import dataclass, field

import numpy as np

from offboard.link import px4
from offboard.link import signing as sg
from offboard.link.mavlink import mavlink  # MAVLink 2 before any pymavlink import
from offboard.link.telemetry import TelemetryError, state_from_odometry

MAV_COMP_ID_ONBOARD_COMPUTER = 191


def param_value(m) -> float:
    """PARAM_VALUE as a number (integer parameters bytewise, as PX4 sends them: offboard.link.px4)."""
    return float(px4.decode_param_value(m.param_value, m.param_type))


def _max_variance(cov, diag) -> float:
    """Largest of the diagonal entries ``diag`` of a MAVLink upper-triangle covariance; NaN when any
    is NaN (PX4: unknown) or the first entry is NaN (MAVLink: the whole matrix unknown)."""
    vals = [float(cov[i]) for i in diag]
    return math.nan if any(math.isnan(v) for v in vals) else max(vals)


class LinkError(RuntimeError):
    """The link cannot be opened or the vehicle does not answer."""


class LinkClosed(LinkError):
    """The vehicle's end of a TCP connection or serial port went away (``VehicleLink.closed`` says how)."""


def _os_error_text(exc: OSError) -> str:
    name = errno.errorcode.get(exc.errno) if isinstance(exc.errno, int) else None
    return f"{name}: {exc.strerror}" if name and exc.strerror else str(exc)


def parse_url(url: str, baud: int = 921600) -> tuple[str, str, int]:
    """-> (kind, host or device, port or baud)."""
    if url.startswith("/dev/") or url.startswith("COM"):
        return "serial", url, int(baud)
    kind, _, rest = url.partition(":")
    if kind == "serial":
        dev, _, b = rest.rpartition(":")
        if not dev or not b.isdigit():
            dev, b = rest, str(baud)
        return "serial", dev, int(b)
    if kind not in ("udpin", "udpout", "tcp"):
        raise LinkError(f"connection URL {url!r}: unknown scheme {kind!r} (udpin:, udpout:, tcp:, serial:)")
    host, _, port = rest.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise LinkError(f"connection URL {url!r}: expected {kind}:HOST:PORT")
    return kind, host, int(port)


class _UdpTransport:
    def __init__(self, kind: str, host: str, port: int):
        self.kind = kind
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        try:
            if kind == "udpin":
                self.sock.bind((host, port))
                self.peer = None
            else:
                self.sock.bind(("0.0.0.0", 0))
                self.peer = (socket.gethostbyname(host), port)
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"{kind}:{host}:{port}: cannot open UDP socket: {exc.strerror or exc}") from exc
        self.sock.setblocking(False)
        self.locked = kind == "udpout"
        self.closed = None   # a UDP socket has no peer that can close it
        self.errors: list[str] = []  # receive errors since the link last drained them

    def fileno(self) -> int:
        return self.sock.fileno()

    def recv(self):
        out = []
        for _ in range(512):
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:  # e.g. ECONNREFUSED (ICMP port unreachable; Linux: connected sockets only)
                self.errors.append(_os_error_text(exc))
                break
            out.append((data, addr))
        return out

    def send(self, buf: bytes) -> bool:
        if self.peer is None:
            return False
        try:
            self.sock.sendto(buf, self.peer)
            return True
        except OSError:
            return False

    def accept_from(self, addr) -> bool:
        return self.peer is None or addr == self.peer

    def lock(self, addr) -> None:
        self.peer = addr
        self.locked = True

    def close(self) -> None:
        self.sock.close()


class _StreamTransport:
    """TCP socket or serial port: one peer by construction."""

    def __init__(self, kind: str, where: str, arg: int):
        self.kind = kind
        self.locked = True
        self.peer = where
        self.closed = None   # why the peer is gone, once it is
        self.errors: list[str] = []
        self._where = f"tcp:{where}:{arg}" if kind == "tcp" else f"serial {where}"
        if kind == "tcp":
            try:
                self.sock = socket.create_connection((where, arg), timeout=5.0)
            except OSError as exc:
                raise LinkError(f"tcp:{where}:{arg}: cannot connect: {exc.strerror or exc}") from exc
            self.sock.setblocking(False)
            self._fd = self.sock
        else:
            try:
                import serial  # pyserial
            except ImportError as exc:
                raise LinkError("serial links need pyserial (a declared dependency: reinstall the package)") from exc
            try:
                self._fd = serial.Serial(where, baudrate=arg, timeout=0)
            except (OSError, ValueError) as exc:
                raise LinkError(f"serial {where} at {arg} baud: cannot open: {exc}") from exc
            self.sock = None

    def fileno(self) -> int:
        return self._fd.fileno()

    def recv(self):
        if self.closed:
            return []
        try:
            data = self._fd.recv(65535) if self.sock is not None else self._fd.read(65535)
        except (BlockingIOError, InterruptedError):
            return []
        except OSError as exc:  # ECONNRESET; a serial device gone (pyserial's SerialException is an OSError)
            self.closed = f"{self._where}: {_os_error_text(exc)}"
            return []
        if not data:
            if self.sock is not None:  # a readable TCP socket with nothing to read: the peer closed it
                self.closed = f"{self._where}: the vehicle closed the connection"
            return []  # serial, timeout 0: no data yet (a vanished device raises instead)
        return [(data, self.peer)]

    def send(self, buf: bytes) -> bool:
        if self.closed:
            return False
        try:
            if self.sock is not None:
                self.sock.sendall(buf)
            else:
                self._fd.write(buf)
            return True
        except (BlockingIOError, InterruptedError):
            return False  # buffer full: this frame is lost, the link is not
        except OSError as exc:  # EPIPE, ECONNRESET, a serial write failing
            self.closed = f"{self._where}: {_os_error_text(exc)}"
            return False

    def accept_from(self, addr) -> bool:
        return True

    def lock(self, addr) -> None:
        pass

    def close(self) -> None:
        self._fd.close()


@dataclass
class Telemetry:
    """Latest vehicle state as the link saw it (times: our clock, and the vehicle's boot time)."""
    x: np.ndarray | None = None            # paper-frame state from ODOMETRY
    x_time_usec: int = -1                  # vehicle time of x
    refused_time_usec: int = -1            # vehicle time of the newest ODOMETRY refused for its content
                                           # (its stamp passed the time checks; lockstep: a step all the same)
    x_received_s: float = -math.inf       # our clock when x arrived
    x_backlog_s: float = 0.0               # how much later than the least-delayed ODOMETRY it arrived
    _min_delay_s: float = math.inf         # min over (our clock - vehicle time), forgetting 100 ppm
    _min_delay_at: float = 0.0
    heartbeat_s: float = -math.inf
    custom_mode: int = 0
    base_mode: int = 0
    system_status: int = 0
    landed_state: int = 0                  # MAV_LANDED_STATE: 1 on ground, 2 in air, 3 takeoff, 4 landing
    mav_type: int | None = None            # HEARTBEAT.type (PX4's MAV_TYPE parameter)
    flight_sw_version: int | None = None   # AUTOPILOT_VERSION (offboard.link.px4.decode_flight_sw_version)
    x_reset_counter: int | None = None     # ODOMETRY.reset_counter of x (EKF2 resets: position/heading jumps)
    x_position_var_m2: float = math.nan    # largest position variance on ODOMETRY's diagonal (NaN = unknown)
    x_velocity_var_m2_s2: float = math.nan  # largest linear-velocity variance (NaN = unknown)
    estimator_flags: int | None = None     # ESTIMATOR_STATUS.flags (ESTIMATOR_STATUS_FLAGS)
    estimator_status_s: float = -math.inf  # our clock when it arrived
    params: dict = field(default_factory=dict)
    statustext: list = field(default_factory=list)

    @property
    def armed(self) -> bool:
        return bool(self.base_mode & px4.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def mode(self) -> str:
        return px4.mode_name(self.custom_mode)

    @property
    def on_ground(self) -> bool:
        """EXTENDED_SYS_STATE said ON_GROUND (PX4's land detector: up to ~1 s late)."""
        return self.landed_state == mavlink.MAV_LANDED_STATE_ON_GROUND


# COMMAND_LONG resend policy: a command fails only if all tries lose the command or its ACK; at 20 % loss
# each way one try fails with 1 - 0.8**2 = 0.36, eight with 0.36**8 ~ 3e-4 (4 s on a dead link)
COMMAND_TIMEOUT_S = 0.5
COMMAND_TRIES = 8


class VehicleLink:
    def __init__(self, url: str, *, vehicle_sysid: int = 1, vehicle_compid: int = 1, source_system: int = 1,
                 source_component: int = MAV_COMP_ID_ONBOARD_COMPUTER, baud: int = 921600, tlog=None,
                 clock=time.monotonic, heartbeat_period_s: float = 1.0, signing_key_file: str = "",
                 require_signed: bool = True, signing_future_window_s: float = 60.0,
                 command_timeout_s: float = COMMAND_TIMEOUT_S, command_tries: int = COMMAND_TRIES):
        self.url = url
        kind, where, arg = parse_url(url, baud)
        # the key file is checked before any socket is opened (SigningError names the file)
        self.signing = (sg.Signing(signing_key_file, "offboard", require=require_signed,
                                   future_window_s=signing_future_window_s) if signing_key_file else None)
        try:
            self.transport = (_UdpTransport(kind, where, arg) if kind.startswith("udp")
                              else _StreamTransport(kind, where, arg))
        except BaseException:
            if self.signing is not None:
                self.signing.close()
            raise
        self.vehicle_sysid = vehicle_sysid
        self.vehicle_compid = vehicle_compid
        self.command_timeout_s = command_timeout_s
        self.command_tries = command_tries
        self.mav = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self._rx = self.mav  # parser
        if self.signing is not None:
            self.signing.attach(self.mav, link_id=0)  # self.mav encodes and signs ...
            self._rx = mavlink.MAVLink(None, srcSystem=source_system, srcComponent=source_component)
            self._rx.robust_parsing = True  # ... a key-less parser leaves signature checks to us
        self.tlog = tlog
        self.clock = clock
        self.tel = Telemetry()
        self.max_time_jump_s = 0.5  # ODOMETRY time may not run ahead of our clock by more than this
        self.heartbeat_period_s = heartbeat_period_s
        self._next_heartbeat = -math.inf
        self._acks: dict[int, list] = {}
        self._acks_wanted: set[int] = set()
        self.counts = {"rx_frames": 0, "tx_frames": 0, "tx_failed": 0, "bad_data": 0, "foreign_address": 0,
                       "foreign_system": 0, "bad_telemetry": 0, "odometry_not_newer": 0}
        self.tx_by_type: dict[str, int] = {}
        self.rx_by_type: dict[str, int] = {}
        self.last_telemetry_error: str | None = None
        self.last_rx_error: str | None = None
        # counter name -> what it counts in words, for the refusals a timeout message explains
        self.refusal_kinds = {"odometry_not_newer": "time stamp not newer than the last one used",
                              "odometry_time_jump": "time stamp leaping ahead of our clock"}
        self.on_message = None  # optional callback(msg) for every accepted frame

    # ---------------------------------------------------------------- lifecycle
    @property
    def closed(self) -> str | None:
        """Why the vehicle is unreachable (its TCP end or serial device went away), or None."""
        return self.transport.closed

    def close(self) -> None:
        try:
            self.transport.close()
        finally:
            if self.signing is not None:
                self.signing.close()  # persists the last time stamps

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---------------------------------------------------------------- sending
    def send(self, msg) -> bool:
        buf = msg.pack(self.mav) if self.signing is None else self.signing.pack(msg, self.mav)
        ok = self.transport.send(buf)
        if ok:
            self.counts["tx_frames"] += 1
            t = msg.get_type()
            self.tx_by_type[t] = self.tx_by_type.get(t, 0) + 1
            if self.tlog is not None:
                self.tlog.write(buf)
        else:
            self.counts["tx_failed"] += 1
        return ok

    def heartbeat_if_due(self) -> None:
        now = self.clock()
        if now >= self._next_heartbeat:
            self._next_heartbeat = now + self.heartbeat_period_s
            self.send(self.mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID,
                                                0, 0, mavlink.MAV_STATE_ACTIVE))

    # ---------------------------------------------------------------- receiving
    def poll(self, timeout_s: float = 0.0) -> int:
        """Wait up to ``timeout_s`` for data; process everything available. Returns frames accepted.
        ``LinkClosed`` once the peer is gone (after using what it sent before it went)."""
        self.raise_if_closed()
        if timeout_s > 0:
            try:
                select.select([self.transport], [], [], timeout_s)
            except InterruptedError:
                pass
        n = 0
        received = self.transport.recv()
        for err in self.transport.errors:
            self.counts["rx_errors"] = self.counts.get("rx_errors", 0) + 1
            self.last_rx_error = err
        self.transport.errors.clear()
        for data, addr in received:
            if not self.transport.accept_from(addr):
                self.counts["foreign_address"] += 1
                continue
            try:
                msgs = self._rx.parse_buffer(data) or []
            except Exception:  # robust parsing should not raise; count it if it does
                self.counts["bad_data"] += 1
                continue
            for m in msgs:
                n += self._accept(m, addr)
        self.raise_if_closed()
        return n

    def raise_if_closed(self) -> None:
        """LinkClosed if the peer is gone (found by a read or a write); counted once as ``peer_closed``."""
        if self.transport.closed:
            if not self.counts.get("peer_closed"):
                self.counts["peer_closed"] = 1
            raise LinkClosed(f"vehicle unreachable: {self.transport.closed}")

    def _accept(self, m, addr) -> int:
        t = m.get_type()
        if t == "BAD_DATA" or t.startswith("UNKNOWN"):
            self.counts["bad_data"] += 1
            return 0
        outcome = None
        if self.signing is not None:
            outcome = self.signing.admit(m.get_msgbuf())
            if outcome not in (sg.ACCEPTED, sg.ACCEPTED_UNSIGNED):
                key = "signing_" + outcome
                self.counts[key] = self.counts.get(key, 0) + 1
                return 0
        if (m.get_srcSystem(), m.get_srcComponent()) != (self.vehicle_sysid, self.vehicle_compid):
            self.counts["foreign_system"] += 1
            return 0
        if not self.transport.locked:
            if t != "HEARTBEAT":
                return 0
            if outcome == sg.ACCEPTED_UNSIGNED and self.signing.require:
                # an unsigned HEARTBEAT is let through, but must not choose where our commands go
                self.counts["signing_unsigned_peer_lock"] = self.counts.get("signing_unsigned_peer_lock", 0) + 1
                return 0
            self.transport.lock(addr)
        self.counts["rx_frames"] += 1
        self.rx_by_type[t] = self.rx_by_type.get(t, 0) + 1
        if self.tlog is not None:
            self.tlog.write(m.get_msgbuf())
        now = self.clock()
        tel = self.tel
        if t == "HEARTBEAT":
            tel.heartbeat_s = now
            tel.custom_mode = m.custom_mode
            tel.base_mode = m.base_mode
            tel.system_status = m.system_status
            tel.mav_type = m.type
        elif t == "ODOMETRY":
            if m.time_usec <= tel.x_time_usec:
                self.counts["odometry_not_newer"] += 1  # duplicate, reordered or time going backwards
            elif tel.x_time_usec >= 0 and (m.time_usec - tel.x_time_usec) * 1e-6 > \
                    (now - tel.x_received_s) + self.max_time_jump_s:
                # vehicle time leaping ahead of ours: a forged or corrupt stamp would otherwise make
                # every real frame look old (telemetry frozen). Not stored, counted.
                self.counts["odometry_time_jump"] = self.counts.get("odometry_time_jump", 0) + 1
            else:
                try:
                    tel.x = state_from_odometry(m)
                    tel.x_time_usec = m.time_usec
                    tel.x_received_s = now
                    tel.x_reset_counter = m.reset_counter
                    tel.x_position_var_m2 = _max_variance(m.pose_covariance, (0, 6, 11))
                    tel.x_velocity_var_m2_s2 = _max_variance(m.velocity_covariance, (0, 6, 11))
                    # a frame that sat in a socket buffer (stall, burst) arrives late: measure it
                    # against the least-delayed one seen (allowing 100 ppm clock drift)
                    delay = now - m.time_usec * 1e-6
                    floor = tel._min_delay_s + 1e-4 * (now - tel._min_delay_at)
                    if delay <= floor:
                        tel._min_delay_s, tel._min_delay_at = delay, now
                        floor = delay
                    tel.x_backlog_s = delay - floor
                except TelemetryError as exc:
                    if m.time_usec > tel.refused_time_usec:
                        tel.refused_time_usec = m.time_usec
                    self.counts["bad_telemetry"] += 1
                    key = "bad_telemetry_" + exc.reason
                    self.counts[key] = self.counts.get(key, 0) + 1
                    self.refusal_kinds[key] = exc.kind
                    self.last_telemetry_error = str(exc)
        elif t == "EXTENDED_SYS_STATE":
            tel.landed_state = m.landed_state
        elif t == "ESTIMATOR_STATUS":
            tel.estimator_flags = m.flags
            tel.estimator_status_s = now
        elif t == "AUTOPILOT_VERSION":
            tel.flight_sw_version = m.flight_sw_version
        elif t == "COMMAND_ACK":
            if m.command in self._acks_wanted:  # only commands we sent: junk cannot grow this
                self._acks.setdefault(m.command, []).append(m.result)
                del self._acks[m.command][:-8]
        elif t == "PARAM_VALUE":
            if m.param_id in tel.params or len(tel.params) < 512:  # bounded against junk names
                tel.params[m.param_id] = (param_value(m), now)
        elif t == "STATUSTEXT":
            tel.statustext.append((now, m.severity, m.text))
            del tel.statustext[:-100]
        if self.on_message is not None:
            self.on_message(m)
        return 1

    # ---------------------------------------------------------------- waits
    def wait(self, predicate, timeout_s: float, what: str, keep_alive=None) -> None:
        """Poll until predicate() is true; LinkError naming ``what`` on timeout. ``keep_alive`` is
        called between polls (e.g. to keep a setpoint stream flowing)."""
        deadline = self.clock() + timeout_s
        while not predicate():
            now = self.clock()
            if now >= deadline:
                raise LinkError(f"timed out after {timeout_s:.1f} s waiting for {what}")
            self.heartbeat_if_due()
            if keep_alive is not None:
                keep_alive()
            self.poll(min(0.02, deadline - now))

    def wait_vehicle(self, timeout_s: float = 10.0) -> None:
        """Wait for the vehicle's HEARTBEAT and a valid ODOMETRY (asked for with REQUEST_MESSAGE
        every 0.5 s once the heartbeat is in: a lockstep vehicle sends telemetry only per step)."""
        last_req = [-math.inf]

        def ask():
            now = self.clock()
            if self.transport.locked and self.tel.x is None and now - last_req[0] > 0.5:
                last_req[0] = now
                self.send(self.mav.command_long_encode(self.vehicle_sysid, self.vehicle_compid,
                                                       mavlink.MAV_CMD_REQUEST_MESSAGE, 0,
                                                       mavlink.MAVLINK_MSG_ID_ODOMETRY, 0, 0, 0, 0, 0, 0))
        counts0, rx0 = dict(self.counts), dict(self.rx_by_type)
        try:
            self.wait(lambda: self.tel.heartbeat_s > -math.inf and self.tel.x is not None, timeout_s,
                      f"a HEARTBEAT and ODOMETRY from system {self.vehicle_sysid}/{self.vehicle_compid} on {self.url}",
                      ask)
        except LinkClosed:
            raise
        except LinkError as exc:
            raise LinkError(f"{exc}; received: {self.received_since(counts0, rx0)}") from None

    def received_since(self, counts0: dict, rx0: dict) -> str:
        """What came in since the counters were ``counts0``/``rx0`` and why it was not used, in words:
        e.g. "HEARTBEAT, 12 ODOMETRY (12 refused: position beyond 100000 m (12))"."""
        d = {k: v - counts0.get(k, 0) for k, v in self.counts.items() if v - counts0.get(k, 0) > 0}
        rx = {k: v - rx0.get(k, 0) for k, v in self.rx_by_type.items() if v - rx0.get(k, 0) > 0}
        parts = ["HEARTBEAT" if rx.get("HEARTBEAT") else "no HEARTBEAT"]
        refused = {k: n for k, n in d.items() if k in self.refusal_kinds}
        n_odo = rx.get("ODOMETRY", 0)
        if not n_odo:
            parts.append("no ODOMETRY")
        elif refused:
            why = ", ".join(f"{self.refusal_kinds[k]} ({n})" for k, n in sorted(refused.items(), key=lambda kv: -kv[1]))
            parts.append(f"{n_odo} ODOMETRY ({sum(refused.values())} refused: {why})")
            if self.last_telemetry_error:
                parts.append(f"last refused: {self.last_telemetry_error}")
        else:
            parts.append(f"{n_odo} ODOMETRY")
        for key, words in (("foreign_system", f"frames from other systems than {self.vehicle_sysid}/"
                                              f"{self.vehicle_compid} (ignored)"),
                           ("foreign_address", "frames from other addresses than the vehicle's (ignored)"),
                           ("bad_data", "unparsable bytes"),
                           ("rx_errors", f"receive errors (last: {self.last_rx_error})")):
            if d.get(key):
                parts.append(f"{d[key]} {words}")
        signing = sum(n for k, n in d.items() if k.startswith("signing_"))
        if signing:
            parts.append(f"{signing} frames refused by signing checks")
        return "; ".join(parts)

    def command(self, cmd: int, params=(), timeout_s: float | None = None, retries: int | None = None,
                keep_alive=None) -> int:
        """COMMAND_LONG -> the MAV_RESULT of its COMMAND_ACK (sent up to ``retries`` times, by default the
        link's ``command_tries`` with ``command_timeout_s`` each: daemon.yaml link:)."""
        timeout_s = self.command_timeout_s if timeout_s is None else timeout_s
        retries = self.command_tries if retries is None else retries
        p = list(params) + [0.0] * (7 - len(params))
        self._acks.pop(cmd, None)
        self._acks_wanted.add(cmd)
        for attempt in range(retries):
            self.send(self.mav.command_long_encode(self.vehicle_sysid, self.vehicle_compid, cmd, attempt, *p))
            try:
                self.wait(lambda: cmd in self._acks, timeout_s, f"COMMAND_ACK for command {cmd}", keep_alive)
            except LinkClosed:
                raise
            except LinkError:
                continue
            results = self._acks.pop(cmd)
            final = [r for r in results if r != mavlink.MAV_RESULT_IN_PROGRESS]
            return final[-1] if final else results[-1]
        raise LinkError(f"no COMMAND_ACK for command {cmd} after {retries} tries of {timeout_s:.1f} s")

    def set_mode(self, mode: int, keep_alive=None) -> int:
        main, sub = px4.decode_custom_mode(mode)
        base = px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (px4.MAV_MODE_FLAG_SAFETY_ARMED if self.tel.armed else 0)
        return self.command(mavlink.MAV_CMD_DO_SET_MODE, (base, main, sub), keep_alive=keep_alive)

    def arm(self, arm: bool = True, keep_alive=None) -> int:
        return self.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, (1.0 if arm else 0.0,), keep_alive=keep_alive)

    def read_param(self, name: str, timeout_s: float = 1.0, retries: int = 3, keep_alive=None) -> float:
        self.tel.params.pop(name, None)
        for _ in range(retries):
            self.send(self.mav.param_request_read_encode(self.vehicle_sysid, self.vehicle_compid,
                                                         name.encode(), -1))
            try:
                self.wait(lambda: name in self.tel.params, timeout_s, f"PARAM_VALUE {name}", keep_alive)
                return float(self.tel.params[name][0])
            except LinkClosed:
                raise
            except LinkError:
                continue
        raise LinkError(f"parameter {name} not answered after {retries} requests")

    def read_autopilot_version(self, timeout_s: float = 1.0, retries: int = 3, keep_alive=None) -> int:
        """AUTOPILOT_VERSION.flight_sw_version, asked for with REQUEST_MESSAGE (as MAVSDK; then
        REQUEST_AUTOPILOT_CAPABILITIES for vehicles without it). LinkError if never answered."""
        self.tel.flight_sw_version = None
        for attempt in range(retries):
            cmd = mavlink.MAV_CMD_REQUEST_MESSAGE if attempt < retries - 1 else \
                mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
            params = (mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION,) if cmd == mavlink.MAV_CMD_REQUEST_MESSAGE else (1,)
            self.send(self.mav.command_long_encode(self.vehicle_sysid, self.vehicle_compid, cmd, 0,
                                                   *(list(params) + [0.0] * (7 - len(params)))))
            try:
                self.wait(lambda: self.tel.flight_sw_version is not None, timeout_s, "AUTOPILOT_VERSION", keep_alive)
                return int(self.tel.flight_sw_version)
            except LinkError:
                continue
        raise LinkError(f"AUTOPILOT_VERSION not answered after {retries} requests")

    def request_interval(self, msg_id: int, rate_hz: float) -> None:
        """SET_MESSAGE_INTERVAL (fire and forget: the ACK is consumed by later waits)."""
        self.send(self.mav.command_long_encode(self.vehicle_sysid, self.vehicle_compid,
                                               mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id,
                                               1e6 / rate_hz, 0, 0, 0, 0, 0))
