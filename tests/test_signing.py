"""MAVLink 2 signing (offboard/link/signing.py): the frame check against pymavlink's own signing,
key and state files, and the real sim-bridge process requiring signed frames from a signed daemon link."""
from __future__ import annotations

import ast
import os
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from offboard.config import ConfigError, Section  # noqa: E402
from offboard.daemon import DaemonConfig  # noqa: E402
from offboard.link import px4  # noqa: E402
from offboard.link import signing as sg  # noqa: E402
from offboard.link.connection import VehicleLink  # noqa: E402
from offboard.link.tlog import TlogWriter  # noqa: E402
from offboard.simproc import SimProcess, free_udp_port  # noqa: E402
from sim_bridge.config import SimConfig  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
WINDOW = 60 * sg.TS_PER_S


def write_key(path: Path, content: bytes = KEY.hex().encode() + b"\n", mode: int = 0o600) -> str:
    path.write_bytes(content)
    path.chmod(mode)
    return str(path)


def reference_frame(key: bytes, ts: int, *, link_id: int = 0, sysid: int = 1, compid: int = 191, seq: int = 0,
                    msg: str = "command") -> bytes:
    """A frame signed by pymavlink's own signing code (the reference implementation)."""
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = ts
    if msg == "command":
        m = mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, px4.MainMode.AUTO,
                                    px4.AutoSubMode.LOITER, 0, 0, 0, 0)
    else:
        m = mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4)
    return bytes(m.pack(mav))


def unsigned_frame(msg: str = "command", sysid: int = 1, compid: int = 191) -> bytes:
    mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if msg == "command":
        m = mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, px4.MainMode.AUTO,
                                    px4.AutoSubMode.LOITER, 0, 0, 0, 0)
    else:
        m = mav.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 4)
    return bytes(m.pack(mav))


# ------------------------------------------------------------------ the frame check
def test_known_vector_pinned():
    """One pymavlink-signed HEARTBEAT pinned byte for byte (key 01..20 hex, ts 1, link 0, seq 0)."""
    f = reference_frame(KEY, 1, msg="heartbeat")
    header, payload, crc = "fd0901000001bf000000", "000000001208000403", "493e"
    link_ts, sig = "00" "010000000000", "96f92757ee08"
    assert f.hex() == header + payload + crc + link_ts + sig
    assert sg.frame_signature(KEY, f[:-6]).hex() == sig
    assert sg.check_frame(f, KEY, {}, 1, WINDOW) == sg.ACCEPTED


def test_check_frame_against_pymavlink_signing():
    now = sg.signing_time(time.time())  # per test (a stale time would make frames too old)
    streams = {}
    for link_id in (0, 7):
        for k in range(20):
            f = reference_frame(KEY, now + k, link_id=link_id, seq=k)
            assert sg.check_frame(f, KEY, streams, now, WINDOW) == sg.ACCEPTED
            assert sg.check_frame(f, KEY, streams, now, WINDOW) == sg.REPLAYED  # same frame twice
    assert streams == {(1, 191, 0): now + 19, (1, 191, 7): now + 19}
    older = reference_frame(KEY, now + 5)
    assert sg.check_frame(older, KEY, streams, now, WINDOW) == sg.REPLAYED
    # any altered byte, or the wrong key: bad signature, stream time untouched
    good = reference_frame(KEY, now + 100)
    for i in range(len(good)):
        bad = bytearray(good)
        bad[i] ^= 0x40
        r = sg.check_frame(bytes(bad), KEY, streams, now, WINDOW)
        assert r in (sg.BAD_SIGNATURE, sg.MALFORMED), (i, r)
    assert sg.check_frame(reference_frame(OTHER_KEY, now + 100), KEY, streams, now, WINDOW) == sg.BAD_SIGNATURE
    assert sg.check_frame(good[:-1], KEY, streams, now, WINDOW) == sg.MALFORMED
    assert sg.check_frame(unsigned_frame(), KEY, streams, now, WINDOW) == sg.MALFORMED
    assert streams[(1, 191, 0)] == now + 19
    assert sg.check_frame(good, KEY, streams, now, WINDOW) == sg.ACCEPTED


def test_future_and_stale_time_stamps():
    now = sg.signing_time(time.time())  # per test (a stale time would make frames too old)
    streams = {}
    ahead = reference_frame(KEY, now + WINDOW + 1)  # correctly signed, too far ahead
    assert sg.check_frame(ahead, KEY, streams, now, WINDOW) == sg.FUTURE and streams == {}
    assert sg.check_frame(reference_frame(KEY, now + WINDOW), KEY, streams, now, WINDOW) == sg.ACCEPTED
    # a stream never seen that starts more than the window in the past (e.g. a frame from an old run)
    old = reference_frame(KEY, now - WINDOW - 1, link_id=3)
    assert sg.check_frame(old, KEY, streams, now, WINDOW) == sg.STALE and (1, 191, 3) not in streams


def test_forged_future_frame_does_not_lock_out_the_real_sender():
    now = sg.signing_time(time.time())  # per test (a stale time would make frames too old)
    far = now + 365 * 86400 * sg.TS_PER_S
    forged = bytearray(reference_frame(KEY, now))  # the real sender's ids and link ...
    forged[-12:-6] = far.to_bytes(6, "little")          # ... a stamp a year ahead, signature now wrong
    forged = bytes(forged)
    streams = {}
    assert sg.check_frame(forged, KEY, streams, now, WINDOW) == sg.BAD_SIGNATURE
    real = [reference_frame(KEY, now + 1 + k, seq=k) for k in range(5)]
    assert [sg.check_frame(f, KEY, streams, now, WINDOW) for f in real] == [sg.ACCEPTED] * 5
    # pymavlink's own check (the trap we avoid): the forged stamp is stored first, real frames then fail
    p = mavlink.MAVLink(None)
    p.signing.secret_key = KEY
    p.signing.timestamp = now
    assert not p.check_signature(bytearray(forged), 1, 191)
    assert not any(p.check_signature(bytearray(f), 1, 191) for f in real)


def test_admit_policy_and_counts(tmp_path):
    kf = write_key(tmp_path / "key")
    with sg.Signing(kf, "test") as s:
        assert s.admit(unsigned_frame("heartbeat")) == sg.ACCEPTED_UNSIGNED
        assert s.admit(unsigned_frame("command")) == sg.UNSIGNED
        assert s.admit(reference_frame(OTHER_KEY, s.now_ts(), msg="heartbeat")) == sg.BAD_SIGNATURE
        assert s.admit(reference_frame(KEY, s.now_ts(), msg="command")) == sg.ACCEPTED
        assert [s.counts[k] for k in (sg.ACCEPTED_UNSIGNED, sg.UNSIGNED, sg.BAD_SIGNATURE, sg.ACCEPTED)] == [1] * 4
    with sg.Signing(kf, "test", require=False) as s:
        assert s.admit(unsigned_frame("command")) == sg.ACCEPTED_UNSIGNED
        assert s.admit(reference_frame(OTHER_KEY, s.now_ts())) == sg.BAD_SIGNATURE  # bad is never let through


def test_outgoing_frames_verify_and_stay_monotonic(tmp_path):
    kf = write_key(tmp_path / "key")
    frozen = [time.time()]
    with sg.Signing(kf, "tx", wall=lambda: frozen[0]) as s:
        mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
        s.attach(mav, link_id=2)
        frames = [s.pack(mav.heartbeat_encode(18, 8, 0, 0, 4), mav) for _ in range(50)]  # same clock reading
    stamps = [int.from_bytes(f[-12:-6], "little") for f in frames]
    assert stamps == list(range(stamps[0], stamps[0] + 50)) and stamps[0] >= sg.signing_time(frozen[0])
    streams = {}
    assert all(sg.check_frame(f, KEY, streams, stamps[0], WINDOW) == sg.ACCEPTED for f in frames)
    p = mavlink.MAVLink(None)  # and pymavlink's verifier accepts them
    p.signing.secret_key = KEY
    p.signing.timestamp = stamps[0]
    assert all(p.check_signature(bytearray(f), 1, 191) for f in frames)


# ------------------------------------------------------------------ persistence
def test_state_persists_across_restart(tmp_path):
    now = sg.signing_time(time.time())  # per test (a stale time would make frames too old)
    kf = write_key(tmp_path / "key")
    captured = [reference_frame(KEY, now + k, seq=k) for k in range(10)]
    with sg.Signing(kf, "rx") as s:
        assert all(s.admit(f) == sg.ACCEPTED for f in captured)
        mav = mavlink.MAVLink(None)
        s.attach(mav, 0)
        s.pack(mav.heartbeat_encode(18, 8, 0, 0, 4), mav)
        last_out = s.last_out_ts
        with pytest.raises(sg.SigningError, match="in use by another process"):
            sg.Signing(kf, "rx")
    assert oct(os.stat(kf + ".rx.timestamp").st_mode & 0o777) == "0o600"
    with sg.Signing(kf, "rx") as s:
        assert [s.admit(f) for f in captured] == [sg.REPLAYED] * 10
        assert s.admit(reference_frame(KEY, now + 10, seq=10)) == sg.ACCEPTED  # the sender going on: fine
        assert s.next_ts() > last_out
    with sg.Signing(kf, "rx", wall=lambda: sg.SIGNING_EPOCH_UNIX_S + 1.0) as s:  # our clock set back
        assert s.next_ts() > last_out


def test_unclean_stop_moves_persisted_stamps_forward(tmp_path):
    now = sg.signing_time(time.time())  # per test (a stale time would make frames too old)
    kf = write_key(tmp_path / "key")
    t = [0.0]
    s = sg.Signing(kf, "crash", persist_period_s=1.0, clock=lambda: t[0])
    assert s.admit(reference_frame(KEY, now)) == sg.ACCEPTED
    t[0] = 1.5
    assert s.admit(reference_frame(KEY, now + 1)) == sg.ACCEPTED  # persisted now (period due)
    t[0] = 1.6
    after_write = reference_frame(KEY, now + 50_000)  # accepted 0.5 s later, not yet persisted
    assert s.admit(after_write) == sg.ACCEPTED
    os.close(s._lock_fd)  # the process dies: no close()
    with sg.Signing(kf, "crash") as s2:
        assert s2.counts["restored_unclean"] == 1
        assert s2.admit(after_write) == sg.REPLAYED
        assert s2.admit(reference_frame(KEY, now + 3 * sg.TS_PER_S)) == sg.ACCEPTED


def test_state_write_failure_while_running_is_counted_not_raised(tmp_path):
    kf = write_key(tmp_path / "key")
    t = [0.0]
    s = sg.Signing(kf, "rx", clock=lambda: t[0])
    os.unlink(s.state_file)
    os.mkdir(s.state_file)  # the rename onto it now fails
    t[0] = 5.0
    assert s.admit(reference_frame(KEY, s.now_ts())) == sg.ACCEPTED  # the frame still goes through
    s.close()
    assert s.counts["state_write_errors"] == 2 and "cannot write" in s.last_error
    with pytest.raises(sg.SigningError, match="key.rx.timestamp: cannot read"):
        sg.Signing(kf, "rx")  # ... and at the next start it is loud


def test_corrupt_state_file_is_an_error_naming_it(tmp_path):
    kf = write_key(tmp_path / "key")
    Path(kf + ".rx.timestamp").write_text("{not json")
    with pytest.raises(sg.SigningError, match=r"key\.rx\.timestamp: unreadable"):
        sg.Signing(kf, "rx")


# ------------------------------------------------------------------ key file
def test_key_file_formats(tmp_path):
    assert sg.load_key(write_key(tmp_path / "hex")) == KEY
    assert sg.load_key(write_key(tmp_path / "raw", KEY)) == KEY
    assert sg.load_key(write_key(tmp_path / "ro", KEY, 0o400)) == KEY


@pytest.mark.parametrize("content,mode,match", [
    (KEY.hex().encode(), 0o644, r"mode 0644 .*0600"),
    (KEY.hex().encode(), 0o640, r"mode 0640"),
    (KEY[:31], 0o600, r"32 raw bytes or 64 hex"),
    (KEY.hex()[:62].encode() + b"zz", 0o600, r"32 raw bytes or 64 hex"),
    (b"", 0o600, r"found 0 bytes"),
    (bytes(32), 0o600, r"all zeros"),
])
def test_key_file_errors_name_the_file(tmp_path, content, mode, match):
    kf = write_key(tmp_path / "the-key", content, mode)
    with pytest.raises(sg.SigningError, match=match) as ei:
        sg.load_key(kf)
    assert kf in str(ei.value) and KEY.hex() not in str(ei.value)


def test_missing_key_file_and_no_key_in_repr(tmp_path):
    with pytest.raises(sg.SigningError, match="nope: cannot open"):
        VehicleLink(f"udpin:127.0.0.1:{free_udp_port()}", signing_key_file=str(tmp_path / "nope"))
    with sg.Signing(write_key(tmp_path / "k"), "r") as s:
        assert KEY.hex() not in repr(s) and repr(KEY) not in repr(s)
        assert KEY.hex() not in Path(s.state_file).read_text()


# ------------------------------------------------------------------ configuration
def test_config_keys(tmp_path):
    sim = tmp_path / "sim.yaml"
    sim.write_text("signing: {key_file: keys/k, require: false, future_window_s: 30.0}\n")
    cfg = SimConfig.load(sim)
    assert (cfg.signing.key_file, cfg.signing.require, cfg.signing.future_window_s) == \
        (str(tmp_path / "keys/k"), False, 30.0)
    assert SimConfig.load().signing.key_file == ""  # the project's sim.yaml: off
    sim.write_text("signing: {keyfile: k}\n")
    with pytest.raises(ConfigError, match="signing.keyfile: unknown key"):
        SimConfig.load(sim)
    src = str(tmp_path / "daemon.yaml")
    d = DaemonConfig.from_section(Section({"link": {"signing_key_file": "k", "require_signed": False}}, src))
    assert (d.signing_key_file, d.require_signed) == (str(tmp_path / "k"), False)
    d = DaemonConfig.load()
    assert (d.signing_key_file, d.require_signed) == ("", True)


# ------------------------------------------------------------------ MAVLINK20 before import
def _run(code: str) -> str:
    env = {k: v for k, v in os.environ.items() if k != "MAVLINK20"}
    env["PYTHONPATH"] = str(REPO)
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], env=env, capture_output=True, text=True,
                       timeout=60, cwd=str(REPO))
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


_MAVUTIL_PROBE = """
    import os, socket, time
    {pre}
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as v2
    key = bytes(range(1, 33))
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); rx.bind(("127.0.0.1", 0))
    port = rx.getsockname()[1]; rx.close()
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{{port}}", source_system=1, source_component=1)
    conn.setup_signing(key, sign_outgoing=True, link_id=0)
    start = conn.WIRE_PROTOCOL_VERSION
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs = v2.MAVLink(None, 255, 190)
    hb = gcs.heartbeat_encode(6, 8, 0, 0, 4).pack(gcs)           # a plain v2 frame: triggers the switch
    cmd = gcs.command_long_encode(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0).pack(gcs)  # unsigned command
    got = []
    for buf in (hb, cmd):
        tx.sendto(buf, ("127.0.0.1", port))
        m = conn.recv_match(blocking=True, timeout=2)
        got.append(m.get_type() if m is not None else None)
    print(start, conn.WIRE_PROTOCOL_VERSION, conn.mav.signing.secret_key is not None, got[1])
"""


def test_mavlink20_set_before_import_keeps_signing_active():
    # the trap, reproduced: mavutil starts in MAVLink 1, switches on the v2 frame, the key is gone
    # and the unsigned command is accepted
    out = _run(_MAVUTIL_PROBE.format(pre=""))
    assert out == "1.0 2.0 False COMMAND_LONG", out
    # our link module sets MAVLINK20 before pymavlink is imported: mavutil starts in 2.0, no switch,
    # the key stays and the unsigned command is refused
    out = _run(_MAVUTIL_PROBE.format(pre="import offboard.link.connection"))
    assert out == "2.0 2.0 True BAD_DATA", out
    # and our own code path never uses mavutil: the daemon link and the bridge parse with the v2 dialect
    out = _run("""
        import offboard.link.connection as c, sim_bridge.mavlink as b, os
        print(os.environ["MAVLINK20"], c.mavlink.WIRE_PROTOCOL_VERSION, b.mavlink.WIRE_PROTOCOL_VERSION)
    """)
    assert out == "1 2.0 2.0"


def test_vehicle_link_signing_active_from_the_first_frame(tmp_path):
    """The daemon link with a key: the first frames it hears (v1, unsigned v2) never disable signing,
    and an unsigned HEARTBEAT, though let through, does not pick the peer address."""
    kf = write_key(tmp_path / "key")
    link = VehicleLink(f"udpin:127.0.0.1:{free_udp_port()}", signing_key_file=kf)
    port = link.transport.sock.getsockname()[1]
    veh = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def feed(*bufs):
        for buf in bufs:
            veh.sendto(buf, ("127.0.0.1", port))
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            link.poll(0.05)

    try:
        v1 = mavlink.MAVLink(None, 1, 1)
        hb1 = v1.heartbeat_encode(2, 12, 0, 0, 3).pack(v1, force_mavlink1=True)
        assert hb1[0] == 0xFE
        feed(hb1, unsigned_frame("heartbeat", 1, 1))
        assert not link.transport.locked and link.counts["signing_unsigned_peer_lock"] == 2
        feed(reference_frame(KEY, link.signing.now_ts(), sysid=1, compid=1, msg="heartbeat"))
        assert link.transport.locked
        ack = mavlink.MAVLink(None, 1, 1)
        feed(hb1, unsigned_frame("heartbeat", 1, 1), ack.command_ack_encode(176, 0, 0, 0, 1, 191).pack(ack))
        assert link.counts["signing_unsigned"] == 1 and link.rx_by_type.get("COMMAND_ACK", 0) == 0
        assert link.rx_by_type["HEARTBEAT"] == 3  # the signed one, then the two unsigned ones
        assert link._rx.signing.secret_key is None and link.mav.signing.secret_key is not None
    finally:
        veh.close()
        link.close()


# ------------------------------------------------------------------ the real bridge process
def bridge_stats(log_path: Path) -> dict:
    for line in reversed(log_path.read_text().splitlines()):
        if "stats: " in line:
            return ast.literal_eval(line.split("stats: ", 1)[1])
    raise AssertionError(f"no stats line in {log_path}:\n{log_path.read_text()}")


def acks(link) -> int:
    """COMMAND_ACKs received so far, after letting late answers (e.g. to REQUEST_MESSAGE) arrive."""
    end = time.monotonic() + 0.3
    while time.monotonic() < end:
        link.poll(0.05)
    return link.rx_by_type.get("COMMAND_ACK", 0)


def blast(link, frames: list, per_datagram: int = 10) -> None:
    """Send frames from a separate socket (the attacker) to the bridge, keep the link polled."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    target = link.transport.peer
    try:
        for i in range(0, len(frames), per_datagram):
            s.sendto(b"".join(frames[i:i + per_datagram]), target)
            if (i // per_datagram) % 40 == 39:
                link.poll(0.004)
    finally:
        s.close()
    end = time.monotonic() + 1.0
    while time.monotonic() < end:
        link.poll(0.05)


def signed_sim(tmp_path, kf, name="bridge"):
    return SimProcess(lockstep=False, extra_args=["--signing-key", kf], log_level="INFO",
                      log_path=tmp_path / f"{name}.log")


@pytest.mark.exclusive  # a flood of 30 000 frames: alone on the machine
def test_end_to_end_and_30k_attack_frames_refused(tmp_path):
    kf = write_key(tmp_path / "key")
    tlog = TlogWriter(tmp_path / "flight.tlog")
    with signed_sim(tmp_path, kf) as sim:
        link = VehicleLink(sim.connect_url, signing_key_file=kf, tlog=tlog)
        try:
            link.wait_vehicle(20)
            assert link.set_mode(px4.HOLD) == mavlink.MAV_RESULT_ACCEPTED
            assert link.arm() == mavlink.MAV_RESULT_ACCEPTED
            link.wait(lambda: link.tel.armed, 2, "armed")
            assert link.arm(False) == mavlink.MAV_RESULT_ACCEPTED
            assert link.set_mode(px4.POSCTL) == mavlink.MAV_RESULT_ACCEPTED
            link.wait(lambda: link.tel.mode == "POSCTL" and not link.tel.armed, 2, "POSCTL, disarmed")
            assert not any(k.startswith("signing_") for k in link.counts), link.counts  # all telemetry signed
            assert link.signing.counts[sg.ACCEPTED] > 10 and link.signing.counts[sg.ACCEPTED_UNSIGNED] == 0
            tlog.close()
            captured = [f for f in _tlog_frames(tmp_path / "flight.tlog")
                        if f[7] == mavlink.MAVLINK_MSG_ID_COMMAND_LONG and sg.is_signed(f)]
            assert len(captured) >= 4  # the four commands above (HOLD, arm, disarm, POSCTL)

            acks0, setmode = acks(link), unsigned_frame("command")  # DO_SET_MODE -> HOLD
            blast(link, [setmode] * 10_000)
            wrong = sg.Signing(write_key(tmp_path / "other", OTHER_KEY.hex().encode()), "attacker")
            mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
            wrong.attach(mav, 0)
            cmd = mav.command_long_encode(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, px4.MainMode.AUTO,
                                          px4.AutoSubMode.LOITER, 0, 0, 0, 0)
            blast(link, [wrong.pack(cmd, mav) for _ in range(10_000)])
            wrong.close()
            blast(link, (captured * 10_000)[:10_000])
            assert acks(link) == acks0, "an attack frame was acted upon"
            assert link.tel.mode == "POSCTL" and not link.tel.armed
            # the real sender is unaffected
            assert link.set_mode(px4.HOLD) == mavlink.MAV_RESULT_ACCEPTED
            sent = link.tx_by_type["COMMAND_LONG"]
        finally:
            link.close()
    st = bridge_stats(tmp_path / "bridge.log")
    assert st.get("signing_unsigned") == 10_000 and st.get("signing_bad_signature") == 10_000
    assert st.get("signing_replayed") == 10_000 and st.get("signing_dropped") == 30_000
    assert st.get("commands") == sent  # only the real sender's commands reached a handler


def _tlog_frames(path: Path) -> list[bytes]:
    data = path.read_bytes()
    out, i = [], 0
    while i + 8 < len(data):
        i += 8
        n = 10 + data[i + 1] + 2 + (13 if data[i + 2] & 1 else 0) if data[i] == 0xFD else 6 + data[i + 1] + 2
        out.append(data[i:i + n])
        i += n
    return out


def test_forged_future_frame_over_the_wire_and_restart_refuses_old_frames(tmp_path):
    kf = write_key(tmp_path / "key")
    tlog = TlogWriter(tmp_path / "run1.tlog")
    with signed_sim(tmp_path, kf, "bridge1") as sim:
        link = VehicleLink(sim.connect_url, signing_key_file=kf, tlog=tlog)
        try:
            link.wait_vehicle(20)
            # a forged frame with our ids and a stamp a year ahead, then the real sender
            forged = bytearray(reference_frame(KEY, link.signing.now_ts()))
            forged[-12:-6] = (link.signing.now_ts() + 365 * 86400 * sg.TS_PER_S).to_bytes(6, "little")
            blast(link, [bytes(forged)])
            assert link.set_mode(px4.HOLD) == mavlink.MAV_RESULT_ACCEPTED
            assert link.set_mode(px4.POSCTL) == mavlink.MAV_RESULT_ACCEPTED
            sent = link.tx_by_type["COMMAND_LONG"]
        finally:
            link.close()
            tlog.close()
    st = bridge_stats(tmp_path / "bridge1.log")
    assert st.get("signing_bad_signature") == 1 and st.get("commands") == sent
    captured = [f for f in _tlog_frames(tmp_path / "run1.tlog") if f[7] == mavlink.MAVLINK_MSG_ID_COMMAND_LONG]
    assert len(captured) == sent >= 2 and all(sg.is_signed(f) for f in captured)

    # restart both ends: the frames of the last run (seconds old, so the 60 s rule alone would let them
    # in) are refused by the persisted stamps; the restarted daemon link signs newer and is accepted
    with signed_sim(tmp_path, kf, "bridge2") as sim:
        link = VehicleLink(sim.connect_url, signing_key_file=kf)
        try:
            link.wait_vehicle(20)
            acks0 = acks(link)
            sent = link.tx_by_type.get("COMMAND_LONG", 0)
            blast(link, (captured * 100)[:100])
            assert acks(link) == acks0 and link.tel.mode == "POSCTL"
            assert link.set_mode(px4.HOLD) == mavlink.MAV_RESULT_ACCEPTED
            sent = link.tx_by_type["COMMAND_LONG"]
        finally:
            link.close()
    st = bridge_stats(tmp_path / "bridge2.log")
    assert st.get("signing_replayed") == 100 and st.get("commands") == sent


def test_bridge_refuses_a_bad_key_file(tmp_path):
    kf = write_key(tmp_path / "key", mode=0o644)
    r = subprocess.run([sys.executable, "-m", "sim_bridge", "--signing-key", kf, "--listen-port", "0",
                        "--target-port", "9"], capture_output=True, text=True, timeout=60, cwd=str(REPO))
    assert r.returncode == 2 and f"signing key file {kf}: mode 0644" in r.stderr, r.stderr
