"""Bad input against the real bridge process: random bytes, truncated frames, CRC-valid frames with
random payloads, NaN/Inf/out-of-range setpoints, wrong targets, unknown commands, floods. The bridge
must stay up, keep HEARTBEAT and streams, and apply nothing non-finite (it hovers through it)."""
from __future__ import annotations

import math
import struct
import time

import numpy as np
import pytest
from pymavlink.generator.mavcrc import x25crc

from test_sim_support import HOVER_THRUST_01, OFFBOARD, BridgeProcess, mavlink

pytestmark = pytest.mark.exclusive  # suite on two workers: frame floods against the real-time sim

SAFE_COMMANDS = [c for c in range(0, 600) if c not in (
    mavlink.MAV_CMD_COMPONENT_ARM_DISARM, mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_CMD_NAV_TAKEOFF,
    mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_CMD_DO_FLIGHTTERMINATION, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH)]
BAD = [math.nan, math.inf, -math.inf, 1e30, -1e30]


def _frame(msgid: int, payload: bytes, sysid: int, seq: int) -> bytes:
    """A CRC-valid MAVLink 2 frame (unsigned) around an arbitrary payload."""
    hdr = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq & 0xFF, sysid, 191, msgid & 0xFFFF, msgid >> 16)
    crc = x25crc(hdr[1:] + payload)
    crc.accumulate(struct.pack("B", mavlink.mavlink_map[msgid].crc_extra))
    return hdr + payload + struct.pack("<H", crc.crc)


class Fuzzer:
    def __init__(self, mav, seed: int):
        self.rng = np.random.default_rng(seed)
        self.mav = mav
        self.ids = sorted(mavlink.mavlink_map)
        self.hot = [mavlink.MAVLINK_MSG_ID_SET_ATTITUDE_TARGET, mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED,
                    mavlink.MAVLINK_MSG_ID_SET_ACTUATOR_CONTROL_TARGET, mavlink.MAVLINK_MSG_ID_COMMAND_LONG,
                    mavlink.MAVLINK_MSG_ID_COMMAND_INT, mavlink.MAVLINK_MSG_ID_PARAM_SET,
                    mavlink.MAVLINK_MSG_ID_PARAM_REQUEST_READ, mavlink.MAVLINK_MSG_ID_SET_MODE]
        self.seq = 0

    def bad_value(self):
        return BAD[self.rng.integers(len(BAD))]

    def crafted(self) -> bytes:
        """A well-formed message aimed at the vehicle whose used fields are non-finite/out of range,
        or aimed at another system, or an unknown command."""
        r, m, b = self.rng, self.mav, self.bad_value
        k = r.integers(7)
        tgt = (1, 1) if r.random() < 0.8 else (int(r.integers(2, 255)), 1)
        if k == 0:
            rates = [0.0, 0.0, 0.0]
            rates[r.integers(3)] = b()
            msg = m.set_attitude_target_encode(0, *tgt, 128, [0, 0, 0, 0], *rates, float(r.random()))
        elif k == 1:
            thrust = [b(), -0.5, 1.5][r.integers(3)]
            msg = m.set_attitude_target_encode(0, *tgt, int(r.choice([7, 128])), [1, 0, 0, 0], 0, 0, 0, thrust)
        elif k == 2:
            q = [1.0, 0.0, 0.0, 0.0]
            q[r.integers(4)] = b()
            msg = m.set_attitude_target_encode(0, *tgt, 7, q, 0, 0, 0, 0.5)
        elif k == 3:
            c = [0.0, 0.0, 0.0, 0.5, 0, 0, 0, 0]
            c[r.integers(4)] = [b(), 1.5, -2.0][r.integers(3)]
            msg = m.set_actuator_control_target_encode(0, 0, *tgt, c)
        elif k == 4:
            v = [0.0] * 9
            v[r.integers(6)] = b()
            msg = m.set_position_target_local_ned_encode(0, *tgt, 1, int(r.choice([2552, 2503, 0])), *v, b(), b())
        elif k == 5:
            msg = m.command_long_encode(*tgt, int(r.choice(SAFE_COMMANDS + [31011, 4242, 65535])), 0,
                                        *[b() if r.random() < 0.5 else float(r.normal()) for _ in range(7)])
        else:
            name = [b"COM_OF_LOSS_T", b"MIS_TAKEOFF_ALT", b"SIM_MASS", b"COM_OBL_RC_ACT"][r.integers(4)]
            msg = m.param_set_encode(*tgt, name, b(), mavlink.MAV_PARAM_TYPE_REAL32)
        return msg.pack(m)

    def random_frame(self) -> bytes:
        """CRC-valid frame with a random payload, redrawn while it would address this vehicle
        (a random but finite, well-addressed command is legitimate input, not a fault)."""
        r = self.rng
        while True:
            mid = int(r.choice(self.hot)) if r.random() < 0.5 else int(r.choice(self.ids))
            n = int(r.integers(0, 256))
            self.seq += 1
            f = _frame(mid, r.bytes(n), int(r.integers(1, 256)), self.seq)
            try:
                m = self.mav.decode(bytearray(f))
            except Exception:  # undecodable payload: exactly what we want to send
                return f
            if getattr(m, "target_system", 99) not in (0, 1):
                return f

    def datagram(self) -> tuple[bytes, int]:
        """One datagram of several frames of mixed kinds; returns (bytes, frames in it)."""
        r = self.rng
        parts, n = [], int(r.integers(1, 12))
        for _ in range(n):
            k = r.random()
            if k < 0.15:
                parts.append(r.bytes(int(r.integers(1, 300))))           # garbage
            elif k < 0.30:
                f = self.random_frame()
                parts.append(f[:int(r.integers(1, len(f)))])              # truncated
            elif k < 0.70:
                parts.append(self.random_frame())                         # CRC-valid, random payload
            else:
                parts.append(self.crafted())                              # valid, bad values
        return b"".join(parts), n


def _fuzz_while_hovering(tmp_path, n_frames: int, seed: int):
    with BridgeProcess(tmp_path=tmp_path) as b, b.client() as c:
        c.wait_heartbeat()
        for _ in range(10):
            c.rates(0.53)
            time.sleep(0.02)
        assert c.set_mode(OFFBOARD) == 0 and c.arm() == 0
        for _ in range(40):  # lift off and settle
            c.rates(0.53 if _ < 25 else HOVER_THRUST_01)
            time.sleep(0.02)
        fz = Fuzzer(c.mav, seed)
        sent = 0
        last_hb = time.monotonic()
        lp_count = 0
        t0 = time.monotonic()
        next_sp = t0
        z_seen = []
        max_tilt = 0.0
        while sent < n_frames:
            for _ in range(20):
                data, n = fz.datagram()
                c.send_raw(data)
                sent += n
            now = time.monotonic()
            if now >= next_sp:  # the real controller keeps streaming valid hover setpoints at 50 Hz
                c.rates(HOVER_THRUST_01)
                next_sp = now + 0.02
            while (m := c.conn.recv_match(blocking=False)) is not None:
                t = m.get_type()
                if t == "HEARTBEAT" and m.get_srcComponent() == 1:
                    assert m.custom_mode == OFFBOARD, "left OFFBOARD during the fuzz"
                    assert m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
                    last_hb = now
                elif t == "LOCAL_POSITION_NED":
                    lp_count += 1
                    vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
                    assert all(math.isfinite(v) for v in vals), vals
                    z_seen.append(m.z)
                elif t == "ATTITUDE":
                    vals = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
                    assert all(math.isfinite(v) for v in vals), vals
                    max_tilt = max(max_tilt, abs(m.roll), abs(m.pitch))
            assert now - last_hb < 3.0, f"no HEARTBEAT for {now - last_hb:.1f} s after {sent} frames"
            assert b.proc.poll() is None, b.log_text()[-3000:]
        elapsed = time.monotonic() - t0
        # streams kept flowing (50 Hz nominal; the flood may slow it, not stop it)
        assert lp_count / elapsed > 10.0, (lp_count, elapsed)
        assert max_tilt < 1e-6, max_tilt  # no bad rate/attitude setpoint was ever applied
        assert max(z_seen) - min(z_seen) < 0.5
        # still answering, parameters untouched by the NaN PARAM_SETs
        assert c.command(4242) == mavlink.MAV_RESULT_UNSUPPORTED
        c.send(c.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
        assert c.recv("PARAM_VALUE", 3, cond=lambda p: p.param_id == "COM_OF_LOSS_T").param_value == 1.0
        c.send(c.mav.param_request_read_encode(1, 1, b"SIM_MASS", -1))
        assert c.recv("PARAM_VALUE", 3, cond=lambda p: p.param_id == "SIM_MASS").param_value == pytest.approx(1.0)
    assert b.proc.returncode == 0, b.log_text()[-3000:]
    log = b.log_text()
    assert "Traceback" not in log, log[-3000:]
    return sent, elapsed


def test_fuzz_100k_frames_while_hovering(tmp_path):
    sent, elapsed = _fuzz_while_hovering(tmp_path, 100_000, seed=11)
    assert sent >= 100_000


@pytest.mark.slow
def test_fuzz_1m_frames_while_hovering(tmp_path):
    sent, elapsed = _fuzz_while_hovering(tmp_path, 1_000_000, seed=12)
    assert sent >= 1_000_000


def test_flood_of_valid_frames_keeps_heartbeat(tmp_path):
    """A flood far beyond what the parser can take (UDP drops the excess): heartbeat continues."""
    with BridgeProcess(tmp_path=tmp_path) as b, b.client() as c:
        c.wait_heartbeat()
        hb = c.mav.heartbeat_encode(6, 8, 0, 0, 0, 3).pack(c.mav)
        blob = hb * 40
        t_end = time.monotonic() + 4.0
        beats = 0
        while time.monotonic() < t_end:
            for _ in range(50):
                c.send_raw(blob)
            while (m := c.conn.recv_match(blocking=False)) is not None:
                beats += m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
        assert beats >= 3
        # datagrams sent into a full socket buffer are dropped by the kernel: retry like MAVSDK
        for _ in range(20):
            try:
                assert c.command(4242, timeout_s=0.5) == mavlink.MAV_RESULT_UNSUPPORTED
                break
            except AssertionError as exc:
                if "no COMMAND_ACK" not in str(exc):
                    raise
        else:
            pytest.fail("no COMMAND_ACK within 10 s after the flood")
    assert b.proc.returncode == 0
