"""UDP MAVLink server of the simulated vehicle: sockets, real-time pacing or lockstep, and the glue
from received frames to the parts that handle them (docs/sim-bridge.md).

Shaped like PX4's mavlink module. The parts, each in its own module: the simulation without a wire
(``simulation``: truth, battery, sensors, estimator, autopilot), message builders (``telemetry``) and
their rates (``streams``), setpoint receivers (``setpoint_rx``), commands (``commands``, a table from
command id to handler) and the parameter protocol (``parameters``). Sim time (= vehicle boot time)
is ``t_s``; the wall clock is injected (``clock``) and used only for pacing.

Signing (``cfg.signing.key_file``): every frame sent is signed; each link parses with a key-less
parser and every frame is checked by ``offboard.link.signing`` before its handler runs. When
required, unsigned frames other than HEARTBEAT/RADIO_STATUS and all badly signed, replayed or
future-stamped frames are dropped, counted (``signing_<reason>`` in ``stats``) and never acted on.
"""
from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from collections import Counter

from offboard.link import px4
from offboard.link import signing as sg
from sim_bridge import autopilot as ap
from sim_bridge.commands import CommandTable
from sim_bridge.config import SimConfig
from sim_bridge.mavlink import mavlink
from sim_bridge.parameters import ParamProtocol
from sim_bridge.setpoint_rx import SetpointDecoder
from sim_bridge.simulation import Simulation
from sim_bridge.streams import StreamTable, steps_before_due
from sim_bridge.telemetry import Telemetry
from sim_bridge.truthlog import TruthLog

log = logging.getLogger("sim_bridge")


def _reset_parser(mav) -> None:
    """Drop any partial frame held by pymavlink's stream parser (its documented initial state)."""
    mav.buf = bytearray()
    mav.buf_index = 0
    mav.expected_length = mavlink.HEADER_LEN_V1 + 2
    mav.have_prefix_error = False


# A lockstep step's messages share one UDP datagram up to this size (loopback carries 64 KiB; a 0.1 s
# step at 30-50 Hz streams is about 1.5 kB); a longer advance is split, its end in the last datagram.
MAX_DATAGRAM_BYTES = 60000


class Link:
    """One UDP socket: bound to listen_port, sends to a fixed target (like PX4 SITL's links)."""

    def __init__(self, name: str, bind_host: str, listen_port: int, target: tuple[str, int], sysid: int,
                 compid: int):
        self.name = name
        self.target = target
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            self.sock.bind((bind_host, listen_port))
        except OSError as exc:
            self.sock.close()
            raise OSError(f"link {name}: cannot bind {bind_host}:{listen_port}: {exc.strerror}") from exc
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.rx = self.mav  # parser (a separate, key-less one when signing)
        self.signing: sg.Signing | None = None
        self.sent = 0
        self.send_errors = 0

    def enable_signing(self, signing: sg.Signing, link_id: int) -> None:
        """Sign everything sent (as ``link_id``); parse with a parser that has no key, so that
        pymavlink's own signature state machine never runs (offboard/link/signing.py)."""
        self.rx = mavlink.MAVLink(None, srcSystem=self.mav.srcSystem, srcComponent=self.mav.srcComponent)
        self.rx.robust_parsing = True
        signing.attach(self.mav, link_id)
        self.signing = signing

    def send(self, msg) -> None:
        self._sendto(msg.pack(self.mav) if self.signing is None else self.signing.pack(msg, self.mav), 1)

    def send_many(self, msgs) -> None:
        """Several messages in as few datagrams as fit (MAVLink frames back to back; a receiver that
        parses a datagram whole sees them at once, in order)."""
        buf = b""
        n = 0
        for msg in msgs:
            frame = msg.pack(self.mav) if self.signing is None else self.signing.pack(msg, self.mav)
            if buf and len(buf) + len(frame) > MAX_DATAGRAM_BYTES:
                self._sendto(buf, n)
                buf, n = b"", 0
            buf += frame
            n += 1
        if buf:
            self._sendto(buf, n)

    def _sendto(self, buf: bytes, n: int) -> None:
        try:
            self.sock.sendto(buf, self.target)
            self.sent += n
        except OSError as exc:  # nobody listening / buffer full: count, log the first
            self.send_errors += 1
            if self.send_errors == 1 or self.send_errors % 1000 == 0:
                log.warning("link %s: send to %s:%d failed (%d so far): %s", self.name, *self.target,
                            self.send_errors, exc)

    def close(self) -> None:
        self.sock.close()


class LinkSet:
    """The vehicle's UDP links (offboard, optional GCS) with the signing gate: ``broadcast`` sends on
    all, ``poll`` reads what arrived and hands every admitted frame to ``dispatch(link, m)``.
    ``notify(severity, text)`` reports signing drops (at most every 10 s of ``clock``)."""

    def __init__(self, cfg: SimConfig, stats: Counter, clock, notify):
        self.stats = stats
        self.clock = clock
        self.notify = notify
        self.links: list[Link] = []
        self.signing = None
        self._signing_text_s = -math.inf
        lc = cfg.link
        if cfg.signing.key_file:  # SigningError names the file
            self.signing = sg.Signing(cfg.signing.key_file, "sim-bridge", require=cfg.signing.require,
                                      future_window_s=cfg.signing.future_window_s)
        try:
            self.links.append(Link("offboard", lc.bind_host, lc.listen_port, (lc.target_host, lc.target_port),
                                   lc.system_id, lc.component_id))
            if lc.gcs_enabled:
                self.links.append(Link("gcs", lc.bind_host, lc.gcs_listen_port, (lc.target_host, lc.gcs_target_port),
                                       lc.system_id, lc.component_id))
            if self.signing is not None:
                for i, link in enumerate(self.links):
                    link.enable_signing(self.signing, link_id=i)
        except OSError:
            self.close()
            raise

    def close(self) -> None:
        for link in self.links:
            link.close()
        self.links = []
        if self.signing is not None:
            self.signing.close()  # persists the last time stamps (frames of this run stay refused)
            self.signing = None

    def broadcast(self, msg) -> None:
        for link in self.links:
            link.send(msg)

    def broadcast_many(self, msgs) -> None:
        for link in self.links:
            link.send_many(msgs)

    def poll(self, timeout_s: float, dispatch) -> None:
        readable, _, _ = select.select([k.sock for k in self.links], [], [], timeout_s)
        for sock in readable:
            link = next(k for k in self.links if k.sock is sock)
            for _ in range(256):
                try:
                    data, _addr = sock.recvfrom(65535)
                except BlockingIOError:
                    break
                except OSError as exc:
                    self.stats["recv_errors"] += 1
                    log.warning("link %s: receive failed: %s", link.name, exc)
                    break
                self.receive(link, data, dispatch)

    def receive(self, link: Link, data: bytes, dispatch) -> None:
        """Parse one datagram; every well-formed (and, with signing, admitted) frame goes to dispatch."""
        self.stats["datagrams"] += 1
        _reset_parser(link.rx)  # UDP: frames never span datagrams, so a truncated one ends here
        try:
            msgs = link.rx.parse_buffer(data) or []
        except Exception as exc:  # malformed input must never stop the vehicle: count, log, go on
            self.stats["parse_errors"] += 1
            if self.stats["parse_errors"] <= 5:
                log.warning("link %s: parser error (%s); parser reset", link.name, exc)
            return
        for m in msgs:
            if m.get_msgId() < 0:
                self.stats["bad_data"] += 1
                continue
            if self.signing is not None and not self._signed_ok(link, m):
                continue
            self.stats["frames"] += 1
            dispatch(link, m)

    def _signed_ok(self, link: Link, m) -> bool:
        """Signing gate: True lets the frame through; a drop is counted and reported (rate-limited)."""
        outcome = self.signing.admit(m.get_msgbuf())
        self.stats["signing_" + outcome] += 1
        if outcome in (sg.ACCEPTED, sg.ACCEPTED_UNSIGNED):
            return True
        self.stats["signing_dropped"] += 1
        n = self.stats["signing_dropped"]
        if n <= 3 or n % 1000 == 0:
            log.warning("link %s: %s %s from %d/%d dropped (%d dropped so far)", link.name, outcome, m.get_type(),
                        m.get_srcSystem(), m.get_srcComponent(), n)
        now = self.clock()
        if now - self._signing_text_s >= 10.0:
            self._signing_text_s = now
            self.notify(4, f"Signing: {n} frames refused (last: {outcome})")
        return False


class SimBridge:
    """The simulated vehicle endpoint. Use as a context manager; ``serve(stop)`` runs the loop.
    ``sim`` is the simulation (``vehicle``, ``autopilot``, ``estimator`` are its), ``stats`` counts.
    ``truth_log``: a CSV path for the truth at every ODOMETRY instant (``sim_bridge.truthlog``)."""

    def __init__(self, cfg: SimConfig, clock=time.monotonic, truth_log=None):
        cfg.validate()
        self.cfg = cfg
        self.clock = clock
        self.dt_s = cfg.physics_dt_s
        self.stats: Counter = Counter()
        self._status_id = 0
        self.sim = Simulation(cfg, self.statustext)
        self.vehicle, self.autopilot = self.sim.vehicle, self.sim.autopilot
        self.sensors, self.estimator = self.sim.sensors, self.sim.estimator
        self.px4_version = cfg.px4_version_tuple
        self.wire = LinkSet(cfg, self.stats, clock, self.statustext)
        self.mav = self.wire.links[0].mav  # encoder for building messages
        self.telemetry = Telemetry(self.sim, cfg, self.mav)
        if truth_log is not None:
            try:
                self.telemetry.truth_log = TruthLog(truth_log)
            except OSError as exc:
                self.wire.close()
                raise OSError(f"truth log {truth_log}: cannot write: {exc.strerror or exc}") from exc
        self.stream_table = StreamTable(self.telemetry, cfg.streams_hz)
        self.streams = self.stream_table.by_name
        self.commands = CommandTable(self.sim, self.stream_table, self.telemetry, cfg.lockstep, self.statustext,
                                     self._drive_lockstep)
        self.params = ParamProtocol(self.autopilot.params, self.autopilot.set_param, self.mav, self.statustext,
                                    self.stats)
        self.setpoints = SetpointDecoder(self.sim, self.px4_version, self._for_us, self.statustext, self.stats)
        self._handlers = self._handler_table()
        self._lockstep_driven = False
        self._last_drive_wall = 0.0
        self.sim.warm_up()
        self._log_start()

    def _handler_table(self) -> dict:
        """Message id -> handler(link, m)."""
        setpoint, targeted, sp = self._setpoint_handler, self._targeted, self.setpoints
        return {
            mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET: setpoint(sp.attitude_target),
            mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET: setpoint(sp.actuator_control_target),
            mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED: setpoint(sp.position_target_local_ned),
            mavlink.MAVLINK_MSG_ID_SET_MODE: self._set_mode,
            mavlink.MAVLINK_MSG_ID_COMMAND_LONG: targeted(self._command),
            mavlink.MAVLINK_MSG_ID_COMMAND_INT: targeted(self._command),
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ: targeted(self.params.request_read),
            mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: targeted(self.params.request_list),
            mavlink.MAVLINK_MSG_ID_PARAM_SET: targeted(self.params.set),
        }

    def _log_start(self) -> None:
        cfg, lc = self.cfg, self.cfg.link
        log.info("sim-bridge: sysid %d compid %d, %s, physics %.0f Hz, links: %s", lc.system_id, lc.component_id,
                 f"lockstep {cfg.lockstep.step_s} s per setpoint" if cfg.lockstep.enabled else "real time",
                 cfg.physics.rate_hz, ", ".join(f"{k.name} listen {lc.bind_host}:{k.port} -> {k.target[0]}:{k.target[1]}"
                                                for k in self.links))
        if self.wire.signing is not None:
            log.info("MAVLink 2 signing on (key file %s, state %s): %s", cfg.signing.key_file,
                     self.wire.signing.state_file, "unsigned commands refused" if cfg.signing.require
                     else "unsigned frames accepted")

    # ------------------------------------------------------------------ lifecycle
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def close(self) -> None:
        self.wire.close()
        tl, self.telemetry.truth_log = self.telemetry.truth_log, None
        if tl is not None:
            tl.close()  # drains the queue and fsyncs
            if tl.errors:
                log.error("truth log %s: %d rows lost (%s)", tl.path, tl.errors, tl.last_error)
            log.info("truth log %s: %d rows", tl.path, tl.rows)

    @property
    def links(self) -> list[Link]:
        return self.wire.links

    @property
    def t_s(self) -> float:
        """Sim time since boot (what every message's time field carries)."""
        return self.sim.t_s

    @property
    def steps(self) -> int:
        return self.sim.steps

    # ------------------------------------------------------------------ simulation
    def advance(self, n_steps: int) -> None:
        """Run n physics steps (``Simulation.advance``)."""
        self.sim.advance(n_steps)

    def obs(self) -> dict:
        """Measured state (``Simulation.obs``)."""
        return self.sim.obs()

    def emit_streams(self, lockstep_step: bool = False, now_s: float | None = None) -> None:
        """Send every due stream at the current sim time (or ``now_s``, a time within the current
        physics step: real time); after a lockstep step also the step streams (ATTITUDE_QUATERNION,
        LOCAL_POSITION_NED, then ODOMETRY last). HEARTBEAT is a stream like the others (1 Hz of sim
        time): as PX4's, no extra one on a mode or arming change."""
        step = None if now_s is None else self.steps
        for msg in self.stream_table.due(self.t_s if now_s is None else now_s, lockstep_step, step):
            self.wire.broadcast(msg)

    def _drive_lockstep(self, n_steps: int) -> None:
        """Lockstep: a client drove time (setpoint or advance): n steps, then the step telemetry.
        A step stream that falls due inside the step (a step longer than its interval: ODOMETRY at
        30 Hz in a 0.1 s step) is built at the first physics step at or after its time, with that
        step's state, as in real time. The step's messages go out together, in one datagram while
        they fit (``MAX_DATAGRAM_BYTES``), ODOMETRY of the step's end last: a client that reads a
        datagram whole has the step's end when it sees the step's first state."""
        self._lockstep_driven = True
        self._last_drive_wall = self.clock()
        dt = self.dt_s
        left = n_steps
        out = []
        while left > 0:
            k = steps_before_due(self.stream_table.next_step_stream_s(), self.t_s, dt, left)
            if k == 0:
                break
            self.advance(k)
            left -= k
            out += self.stream_table.step_streams_inside(self.t_s)
        self.advance(left)
        out += self.stream_table.due(self.t_s, True, None)
        self.wire.broadcast_many(out)

    def statustext(self, severity: int, text: str) -> None:
        """STATUSTEXT on every link, split into 50-byte chunks with one id when longer."""
        data = text.encode()
        self._status_id = (self._status_id + 1) % 65536 or 1
        chunks = [data[i:i + 50] for i in range(0, len(data), 50)] or [b""]
        for i, c in enumerate(chunks):
            self.wire.broadcast(self.mav.statustext_encode(severity, c, self._status_id if len(chunks) > 1 else 0, i))

    # ------------------------------------------------------------------ loops
    def serve(self, stop: threading.Event) -> None:
        """Run until ``stop`` is set: paced to the wall clock, or lockstep (cfg.lockstep.enabled)."""
        if self.cfg.lockstep.enabled:
            self._serve_lockstep(stop)
        else:
            self._serve_realtime(stop)

    def _serve_realtime(self, stop: threading.Event) -> None:
        dt = self.dt_s
        wall0 = self.clock()
        done = 0
        self.emit_streams()
        while not stop.is_set():
            due = int((self.clock() - wall0) / dt)
            if due - done > int(0.25 / dt):  # fell behind by > 0.25 s: drop the backlog, say so
                self.stats["overruns"] += 1
                log.warning("real-time overrun: %.3f s behind, skipping ahead", (due - done) * dt)
                wall0 += (due - done - 1) * dt
                due = done + 1
            if due > done:
                self.advance(due - done)
                done = due
            # each stream on its own schedule, between physics steps too, with the newest state (as
            # PX4's mavlink module sends the latest estimate when a stream is due): a 200 Hz ODOMETRY
            # of a 250 Hz physics loop arrives every 5 ms, not at 4 / 8 ms
            step_wall = wall0 + done * dt
            self.emit_streams(now_s=self.t_s + min(max(self.clock() - step_wall, 0.0), dt))
            stream_wall = step_wall + (self.stream_table.next_due_s(self.steps) - self.t_s)
            wait = min(step_wall + dt, stream_wall) - self.clock()
            self.wire.poll(max(0.0, min(wait, 0.05)), self.dispatch)

    def _serve_lockstep(self, stop: threading.Event) -> None:
        ls = self.cfg.lockstep
        dt = self.dt_s
        self.emit_streams(lockstep_step=True)
        last_hb = self.clock()
        idle_ref = None
        idle_done = 0
        while not stop.is_set():
            now = self.clock()
            idle = (self._lockstep_driven and ls.idle_after_s > 0.0
                    and now - self._last_drive_wall > ls.idle_after_s)
            if idle:
                if idle_ref is None or idle_ref < self._last_drive_wall:
                    idle_ref, idle_done = now, 0
                    self.stats["idle_periods"] += 1
                due = int((now - idle_ref) / dt)
                if due > idle_done:
                    self.advance(due - idle_done)
                    idle_done = due
                    self.emit_streams()
                timeout = dt
            else:
                if now - max(last_hb, self._last_drive_wall) >= ls.idle_heartbeat_s:
                    # time frozen: keep the link alive and let late clients see the state
                    for msg in self.stream_table.idle_repeat():
                        self.wire.broadcast(msg)
                    last_hb = now
                timeout = min(0.05, ls.idle_heartbeat_s)
            self.wire.poll(timeout, self.dispatch)

    # ------------------------------------------------------------------ receivers
    def receive(self, link: Link, data: bytes) -> None:
        """Parse one datagram and dispatch every frame to its handler."""
        self.wire.receive(link, data, self.dispatch)

    def dispatch(self, link: Link, m) -> None:
        h = self._handlers.get(m.get_msgId())
        if h is None:
            self.stats["unhandled"] += 1
            return
        try:
            h(link, m)
        except Exception:  # a handler bug: loud, counted, the vehicle keeps flying
            self.stats["handler_errors"] += 1
            log.exception("handler for %s failed (error #%d)", m.get_type(), self.stats["handler_errors"])

    def _for_us(self, target_system: int, target_component: int) -> bool:
        lc = self.cfg.link
        ok = target_system in (0, lc.system_id) and target_component in (0, lc.component_id)
        if not ok:
            self.stats["wrong_target"] += 1
        return ok

    def _targeted(self, handler):
        """A handler that runs only for frames addressed to this vehicle (or broadcast)."""
        def run(link, m):
            if self._for_us(m.target_system, m.target_component):
                handler(link, m)
        return run

    def _setpoint_handler(self, decode):
        """A setpoint message: decoded (None = dropped or rejected), then proof of life for the
        autopilot and, in lockstep, one step of time."""
        def run(link, m):
            sp = decode(m)
            if sp is None:
                return
            self.autopilot.on_setpoint(sp)
            self.stats["setpoints"] += 1
            if self.cfg.lockstep.enabled:
                self._drive_lockstep(self.cfg.substeps_per_lockstep)
        return run

    def _set_mode(self, link, m) -> None:
        """SET_MODE (the message; only system-targeted)."""
        if m.target_system not in (0, self.cfg.link.system_id):
            self.stats["wrong_target"] += 1
            return
        mode = ap.mode_from_px4(*px4.decode_custom_mode(m.custom_mode))
        if mode is None or not m.base_mode & px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            self.statustext(4, f"SET_MODE {m.custom_mode} not supported")
            return
        self.autopilot.command_set_mode(mode, self.t_s)
        self.emit_streams()

    def _command(self, link, m) -> None:
        """COMMAND_LONG / COMMAND_INT: run from the table, ACK, then the follow-up (a requested
        message, a lockstep step), then whatever stream is due."""
        self.stats["commands"] += 1
        if m.get_msgId() == mavlink.MAVLINK_MSG_ID_COMMAND_INT:
            p = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        else:
            p = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        result, after = self.commands.run(m.command, p)
        link.send(self.mav.command_ack_encode(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent()))
        if after is not None:
            after(link)
        self.emit_streams()  # a state change shows with the next 1 Hz HEARTBEAT
