"""A fault-injecting UDP relay on 127.0.0.1 between the daemon and the sim bridge (docs/reliability.md).

    bridge (listen B) --telemetry--> proxy.vehicle_side (V) ... proxy.daemon_side (P) --> daemon (udpin D)
    daemon (udpin D)  --setpoints--> proxy.daemon_side (P) ... proxy.vehicle_side (V) --> bridge (B)

The bridge runs with ``--target-port V``; the daemon with ``--connect udpin:127.0.0.1:D``; it locks on
P (the address its first vehicle HEARTBEAT came from) and replies there. Faults, per direction
("up" = daemon -> vehicle, "down" = vehicle -> daemon), all from one seeded generator:
``cut(s)`` drops everything both ways for s seconds, ``loss`` a fraction of datagrams, ``jitter_s``
a uniform extra delay in [0, jitter_s] (reorders as a side effect), ``reorder`` a fraction held back
by ``reorder_s``, ``dup`` a fraction sent twice, ``mutate_down(data) -> list of datagrams`` rewrites
telemetry (bad ODOMETRY, a second vehicle). Every frame seen is parsed and its arrival time noted
(HEARTBEAT modes, STATUSTEXT, setpoints, commands), so a test can tell what crossed when.

The daemon-side socket is bound with SO_REUSEPORT so another process (a fuzzer) can bind the same
address and send frames that come "from the vehicle"; such a socket must be connect()ed elsewhere so
the kernel keeps delivering the daemon's replies to the proxy (see ``vehicle_address_sender``).
"""
from __future__ import annotations

import heapq
import os
import select
import socket
import subprocess
import sys
import threading
import time

os.environ.setdefault("MAVLINK20", "1")
import numpy as np  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from offboard.simproc import SimProcess, free_udp_port  # noqa: E402

SETPOINT_TYPES = ("SET_ATTITUDE_TARGET", "SET_ACTUATOR_CONTROL_TARGET", "SET_POSITION_TARGET_LOCAL_NED")
KEEP = ("HEARTBEAT", "STATUSTEXT", "COMMAND_LONG", "COMMAND_ACK")  # frames stored whole (low rate)


def _parser():
    p = mavlink.MAVLink(None)
    p.robust_parsing = True
    return p


class FaultProxy:
    def __init__(self, bridge_port: int, daemon_port: int, seed: int = 0):
        self.bridge_addr = ("127.0.0.1", bridge_port)
        self.daemon_addr = ("127.0.0.1", daemon_port)
        self.vside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.vside.bind(("127.0.0.1", 0))
        self.dside = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.dside.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        self.dside.bind(("127.0.0.1", 0))
        for s in (self.vside, self.dside):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            s.setblocking(False)
        self.vehicle_side_port = self.vside.getsockname()[1]
        self.daemon_side_port = self.dside.getsockname()[1]
        self.rng = np.random.default_rng(seed)
        self.loss = {"up": 0.0, "down": 0.0}
        self.jitter_s = 0.0
        self.reorder = 0.0
        self.reorder_s = 0.03
        self.dup = 0.0
        self.mutate_down = None
        self.drop_up_if = None  # callable(datagram) -> True to drop this daemon -> vehicle datagram
        self.cut_from = None
        self.cut_until = -1.0
        self.counts = {d: {"rx": 0, "sent": 0, "cut": 0, "lost": 0, "dup": 0, "held": 0} for d in ("up", "down")}
        # (t_monotonic, type, msg, delivered) for every parsed frame
        self.frames = {"up": [], "down": []}
        self.other = {"up": {}, "down": {}}  # counts of the frames not stored
        self._parsers = {"up": _parser(), "down": _parser()}
        self._queue = []
        self._seq = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="faultproxy", daemon=True)

    # ------------------------------------------------------------ controls
    def cut(self, duration_s: float) -> float:
        """Drop everything both ways from now for ``duration_s``; returns the start time."""
        now = time.monotonic()
        with self._lock:
            self.cut_from = now
            self.cut_until = now + duration_s
        return now

    def set_degraded(self, loss=0.0, jitter_s=0.0, reorder=0.0, dup=0.0) -> None:
        with self._lock:
            self.loss = {"up": loss, "down": loss}
            self.jitter_s, self.reorder, self.dup = jitter_s, reorder, dup

    def start(self) -> "FaultProxy":
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        self.vside.close()
        self.dside.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.close()

    # ------------------------------------------------------------ queries
    def modes(self):
        """[(t, custom_mode)] of every vehicle HEARTBEAT the proxy saw (delivered or not)."""
        return [(t, m.custom_mode) for t, ty, m, _ in list(self.frames["down"]) if ty == "HEARTBEAT"]

    def setpoint_times(self):
        return [t for t, ty, _, _ in list(self.frames["up"]) if ty in SETPOINT_TYPES]

    def up(self, type_name):
        return [(t, m) for t, ty, m, _ in list(self.frames["up"]) if ty == type_name]

    def down(self, type_name):
        return [(t, m) for t, ty, m, _ in list(self.frames["down"]) if ty == type_name]

    # ------------------------------------------------------------ relay
    def _note(self, direction, data, now, delivered):
        try:
            msgs = self._parsers[direction].parse_buffer(data) or []
        except Exception:
            return
        for m in msgs:
            t = m.get_type()
            if t in KEEP:  # the message itself for the rare ones, only the time for setpoints
                self.frames[direction].append((now, t, m, delivered))
            elif t in SETPOINT_TYPES:
                self.frames[direction].append((now, t, None, delivered))
            else:
                self.other[direction][t] = self.other[direction].get(t, 0) + 1

    def _handle(self, direction, data, now):
        c = self.counts[direction]
        c["rx"] += 1
        with self._lock:
            cut = self.cut_from is not None and self.cut_from <= now < self.cut_until
            loss, jitter, reorder, dup = self.loss[direction], self.jitter_s, self.reorder, self.dup
        if cut:
            c["cut"] += 1
            self._note(direction, data, now, False)
            return
        if direction == "up" and self.drop_up_if is not None and self.drop_up_if(data):
            c["lost"] += 1
            self._note(direction, data, now, False)
            return
        if loss > 0 and self.rng.random() < loss:
            c["lost"] += 1
            self._note(direction, data, now, False)
            return
        self._note(direction, data, now, True)
        if direction == "down" and self.mutate_down is not None:
            out = self.mutate_down(data)
        else:
            out = [data]
        copies = 2 if dup > 0 and self.rng.random() < dup else 1
        c["dup"] += copies - 1
        for d in out:
            for _ in range(copies):
                delay = self.rng.uniform(0.0, jitter) if jitter > 0 else 0.0
                if reorder > 0 and self.rng.random() < reorder:
                    delay += self.reorder_s
                    c["held"] += 1
                if delay <= 0:
                    self._send(direction, d)
                else:
                    self._seq += 1
                    heapq.heappush(self._queue, (now + delay, self._seq, direction, d))

    def _send(self, direction, data):
        try:
            if direction == "up":
                self.vside.sendto(data, self.bridge_addr)
            else:
                self.dside.sendto(data, self.daemon_addr)
            self.counts[direction]["sent"] += 1
        except OSError:
            pass

    def _run(self):
        socks = [self.vside, self.dside]
        while not self._stop.is_set():
            now = time.monotonic()
            while self._queue and self._queue[0][0] <= now:
                _, _, direction, d = heapq.heappop(self._queue)
                self._send(direction, d)
            timeout = 0.02
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0][0] - now))
            r, _, _ = select.select(socks, [], [], timeout)
            for s in r:
                for _ in range(256):
                    try:
                        data, addr = s.recvfrom(65535)
                    except (BlockingIOError, InterruptedError):
                        break
                    except OSError:
                        break
                    now = time.monotonic()
                    if s is self.vside and addr == self.bridge_addr:
                        self._handle("down", data, now)
                    elif s is self.dside and addr == self.daemon_addr:
                        self._handle("up", data, now)


class ProxiedSim(SimProcess):
    """A sim-bridge process whose telemetry goes through a FaultProxy; ``connect_url`` is the daemon's."""

    def __init__(self, *a, seed: int = 0, **kw):
        super().__init__(*a, **kw)
        self.daemon_port = free_udp_port()
        self.proxy = FaultProxy(self.vehicle_port, self.daemon_port, seed=seed)
        i = self.args.index("--target-port")
        self.args[i + 1] = str(self.proxy.vehicle_side_port)

    @property
    def connect_url(self) -> str:
        return f"udpin:127.0.0.1:{self.daemon_port}"

    def __enter__(self):
        self.proxy.start()
        try:
            return super().__enter__()
        except BaseException:
            self.proxy.close()
            raise

    def close(self):
        try:
            return super().close()
        finally:
            self.proxy.close()


def vehicle_address_sender(port: int) -> socket.socket:
    """A socket bound to the proxy's daemon-side address (SO_REUSEPORT): frames sent from it come,
    for the daemon, from the locked vehicle address. It is connect()ed to the discard port so the
    kernel keeps delivering the daemon's own traffic to the proxy, not to this socket."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    s.bind(("127.0.0.1", port))
    s.connect(("127.0.0.1", 9))
    return s


def rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    return 0


def run_helper(args, **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, *args], **kw)


# ---------------------------------------------------------------- flying through the proxy
from pathlib import Path  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "config" / "missions"
SAFE = {"COM_OBL_RC_ACT": 4}
HOVER_MISSION = """name: {name}
frame: local
start: {{north_m: 0.0, east_m: 0.0, up_m: 0.0}}
limits: {{max_climb_m_s: 1.0, max_descent_m_s: 0.7}}
geofence: {{north_min_m: -3.0, north_max_m: 3.0, east_min_m: -3.0, east_max_m: 3.0, up_max_m: 5.0}}
segments:
  - type: takeoff
    up_m: 2.0
  - type: hover
    duration_s: {hover_s}
  - type: land
"""


def hover_mission(tmp_path, hover_s=8.0, name="hover", land=True):
    """Take off to 2 m, hover, land; ``land=False`` ends in the air (fly with end_action hold: the
    shortest flight that still has a hand-over)."""
    p = Path(tmp_path) / f"{name}.yaml"
    text = HOVER_MISSION.format(name=name, hover_s=hover_s)
    if not land:
        text = text.replace("  - type: land\n", "")
    p.write_text(text)
    return p


def fly_mission(sim, mission_path, log_dir, progress=None, ctrl_over=None, **cfg_over):
    """fly() the mission file against ``sim`` (a SimProcess or ProxiedSim) in this process."""
    from offboard.control.mpc import ControllerConfig
    from offboard.daemon import DaemonConfig, fly
    from offboard.mission import load_mission
    from offboard.model.params import VehicleParams
    params = VehicleParams.load()
    m = load_mission(mission_path, params)
    ctrl = ControllerConfig.load()
    if ctrl_over:
        ctrl = ctrl.with_(**ctrl_over)
    cfg = DaemonConfig.load().with_(log_dir=str(log_dir), plots=False, connect=sim.connect_url, **cfg_over)
    return fly(cfg, ctrl, params, m.trajectory(), m.duration_s, m.name, progress=progress,
               geofence=m.geofence, start_ned_m=m.start_ned_m)


def read_tlog_frames(path):
    """[(t_wall_s, msg)] of every frame in a tlog, read with pymavlink's own tlog reader."""
    from pymavlink import mavutil
    m = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    out = []
    while True:
        msg = m.recv_match()
        if msg is None:
            break
        if msg.get_type() == "BAD_DATA":
            out.append((getattr(msg, "_timestamp", None), msg))
            continue
        out.append((msg._timestamp, msg))
    m.close()
    return out


def odometry_hz(tlog, skip_s: float = 0.0) -> float:
    """The vehicle's ODOMETRY rate over a run, on its own clock (time_usec) from the run's tlog,
    leaving out the first ``skip_s`` seconds."""
    usec = [m.time_usec for _, m in read_tlog_frames(tlog) if m.get_type() == "ODOMETRY" and m.get_srcSystem() == 1]
    usec = [u for u in usec if u >= usec[0] + skip_s * 1e6]
    return (len(usec) - 1) / ((usec[-1] - usec[0]) * 1e-6)


def events(summary, text):
    return [e for e in summary["events"] if text in e["text"]]


# ---------------------------------------------------------------- hostile senders (run as a process)
import struct  # noqa: E402

from pymavlink.generator.mavcrc import x25crc  # noqa: E402

# the messages the daemon's link handles (offboard/link/connection.py VehicleLink._accept)
HANDLED = ("HEARTBEAT", "ODOMETRY", "EXTENDED_SYS_STATE", "COMMAND_ACK", "PARAM_VALUE", "STATUSTEXT",
           "ESTIMATOR_STATUS", "AUTOPILOT_VERSION")
# with the vehicle's own sysid/compid from its own address, a well-formed frame of these IS the vehicle
# (nothing tells them apart on an unsigned link): random payloads of them are sent with other ids
AUTHORITATIVE = ("HEARTBEAT", "EXTENDED_SYS_STATE", "ESTIMATOR_STATUS", "AUTOPILOT_VERSION")


def crc_frame(msgid: int, payload: bytes, sysid: int, compid: int, seq: int) -> bytes:
    """A CRC-valid unsigned MAVLink 2 frame around an arbitrary payload."""
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, sysid, compid, msgid & 0xFFFF, msgid >> 16)
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate(struct.pack("B", mavlink.mavlink_map[msgid].crc_extra))
    return hdr + payload + struct.pack("<H", crc.crc)


class FrameFuzzer:
    """Seeded hostile datagrams: random bytes, mutated valid frames, CRC-valid random payloads of
    every message the daemon handles. ``from_vehicle`` = the datagram comes from the locked address:
    then frames that would be legitimate vehicle traffic are redrawn (see AUTHORITATIVE; ODOMETRY
    random payloads that would pass validation are redrawn too)."""

    def __init__(self, seed: int, from_vehicle: bool):
        self.rng = np.random.default_rng(seed)
        self.from_vehicle = from_vehicle
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
        self.seq = 0
        self.ids = [getattr(mavlink, f"MAVLINK_MSG_ID_{n}") for n in HANDLED]
        self.valid = [self._valid(k) for k in range(40)]

    def _valid(self, k):
        m, r = self.mav, self.rng
        c = k % 4
        if c == 0:
            msg = m.heartbeat_encode(2, 12, 1, 393216, 4)
        elif c == 1:
            msg = m.odometry_encode(int(1e6 + k), 1, 12, 0.1, 0.2, -2.0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0,
                                    [0] * 21, [0] * 21, 0, 0, 0)
        elif c == 2:
            msg = m.statustext_encode(4, b"Failsafe: offboard lost, activating Land")
        else:
            msg = m.param_value_encode(b"COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", 4))[0], 6, 10, 3)
        return msg.pack(m)

    def _ids(self):
        r = self.rng
        return (1, 1) if r.random() < 0.5 else (int(r.integers(0, 256)), int(r.integers(0, 256)))

    def one(self) -> bytes:
        r = self.rng
        self.seq += 1
        kind = r.integers(3)
        if kind == 0:
            return r.bytes(int(r.integers(1, 300)))
        if kind == 1:
            while True:
                b = bytearray(self.valid[int(r.integers(len(self.valid)))])
                for _ in range(int(r.integers(1, 6))):
                    b[int(r.integers(len(b)))] ^= int(r.integers(1, 256))
                if r.random() < 0.3:
                    b = b[:int(r.integers(1, len(b)))]
                # a mutation the CRC does not catch (2^-16) that still reads as the vehicle's own
                # frame is, on an unsigned link, the vehicle: redraw it (signing covers that case)
                if not (self.from_vehicle and self._is_vehicle_frame(bytes(b))):
                    return bytes(b)
        while True:
            msgid = self.ids[int(r.integers(len(self.ids)))]
            cls = mavlink.mavlink_map[msgid]
            n = int(r.integers(1, min(255, cls.unpacker.size + 8) + 1))
            payload = r.bytes(n)
            sysid, compid = self._ids()
            if self.from_vehicle and (sysid, compid) == (1, 1):
                name = cls.msgname
                if name in AUTHORITATIVE:
                    continue
                if name == "ODOMETRY" and self._would_pass(msgid, payload):
                    continue
            return crc_frame(msgid, payload, sysid, compid, self.seq)

    def _is_vehicle_frame(self, data: bytes) -> bool:
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        try:
            ms = p.parse_buffer(data) or []
        except Exception:
            return False
        return any(m.get_type() in HANDLED and (m.get_srcSystem(), m.get_srcComponent()) == (1, 1) for m in ms)

    def _would_pass(self, msgid, payload) -> bool:
        from offboard.link.telemetry import TelemetryError, state_from_odometry
        p = mavlink.MAVLink(None)
        p.robust_parsing = True
        try:
            ms = p.parse_buffer(crc_frame(msgid, payload, 1, 1, 0)) or []
        except Exception:
            return False
        for m in ms:
            if m.get_type() == "ODOMETRY":
                try:
                    state_from_odometry(m)
                    return True
                except TelemetryError:
                    return False
        return False


def _paced_send(socks_frames, n: int, rate_hz: float, deadline_s: float):
    """Send n datagrams round-robin over (socket, generator) pairs at rate_hz; returns counts."""
    sent = [0] * len(socks_frames)
    errors = 0
    t0 = time.monotonic()
    i = 0
    m = len(socks_frames)
    while i < n and time.monotonic() - t0 < deadline_s:
        due = min(n, int((time.monotonic() - t0) * rate_hz) + 1)
        if due <= i:
            time.sleep(0.001)
            continue
        while i < due:  # a burst of what is due (1 ms worth at most, usually)
            j = i % m
            sock, gen, dest = socks_frames[j]
            try:
                sock.sendto(gen(), dest)
                sent[j] += 1
            except OSError:
                errors += 1
            i += 1
    return {"sent": sent, "errors": errors, "wall_s": round(time.monotonic() - t0, 3)}


def main(argv=None) -> int:
    """python tests/faultproxy.py fuzz|flood --daemon-port D --vehicle-port P --n N --rate R --seed S"""
    import argparse
    import json
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=("fuzz", "flood"))
    ap.add_argument("--daemon-port", type=int, required=True)
    ap.add_argument("--vehicle-port", type=int, required=True, help="the proxy's daemon-side port (the locked address)")
    ap.add_argument("--n", type=int, default=100000)
    ap.add_argument("--rate", type=float, default=10000.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--deadline", type=float, default=600.0)
    ap.add_argument("--wait-go", action="store_true", help="after preparing, wait for a line on stdin")
    ap.add_argument("--vehicle-share", type=float, default=0.5, help="fraction sent from the locked address")
    a = ap.parse_args(argv)
    dest = ("127.0.0.1", a.daemon_port)
    spoof = vehicle_address_sender(a.vehicle_port)
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.bind(("127.0.0.1", 0))
    if a.mode == "fuzz":
        fv, fo = FrameFuzzer(a.seed, True), FrameFuzzer(a.seed + 1, False)
        # pre-generate a pool (the generator is slower than the wire); cycle through it
        pool_v = [fv.one() for _ in range(min(a.n, 100000))]
        pool_o = [fo.one() for _ in range(min(a.n, 100000))]
    else:
        rng = np.random.default_rng(a.seed)
        pool_v = [rng.bytes(int(rng.integers(8, 280))) for _ in range(4096)]
        pool_o = pool_v
    cv = iter(lambda c=[0]: pool_v[(c.__setitem__(0, c[0] + 1) or c[0]) % len(pool_v)], None)
    co = iter(lambda c=[0]: pool_o[(c.__setitem__(0, c[0] + 1) or c[0]) % len(pool_o)], None)
    k = max(1, int(round(1.0 / max(a.vehicle_share, 1e-9)))) if a.vehicle_share > 0 else 0
    pairs = []
    if a.vehicle_share >= 1.0:
        pairs = [(spoof, cv.__next__, dest)]
    elif a.vehicle_share <= 0.0:
        pairs = [(other, co.__next__, dest)]
    else:
        pairs = [(spoof, cv.__next__, dest)] + [(other, co.__next__, dest)] * (k - 1)
    print(json.dumps({"ready": True}), flush=True)
    if a.wait_go:
        sys.stdin.readline()  # the caller says go
    out = _paced_send(pairs, a.n, a.rate, a.deadline)
    out["from_vehicle"] = sum(c for (s, _, _), c in zip(pairs, out["sent"]) if s is spoof)
    out["from_other"] = sum(c for (s, _, _), c in zip(pairs, out["sent"]) if s is other)
    del out["sent"]
    print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    raise SystemExit(main())
