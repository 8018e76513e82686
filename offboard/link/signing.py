"""MAVLink 2 message signing: key file, our own signature check, outgoing time stamps, persistence.

Used by both ends (the daemon's ``VehicleLink`` and the simulated vehicle), so the frame check is
one function, ``check_frame``.

Wire format (MAVLink 2 signing spec). A signed frame has incompat flag 0x01 and ends in a 13-byte
block ``link_id (1) | timestamp (6, little-endian) | signature (6)``; the signature is the first 6
bytes of ``sha256(key + frame[:-6])``, i.e. of the key, the 10-byte header (magic included), the
payload, the CRC, the link id and the time stamp. Time stamps count 10 us since 2015-01-01 00:00:00
UTC ("signing time", ``ts`` below).

Why not pymavlink's own check: ``MAVLink.check_signature`` stores a frame's time stamp for its stream
*before* it compares the signature, so one forged frame with a far-future stamp makes every later
real frame look like a replay. Here a stream's time stamp advances only after a valid signature, a
stamp more than ``future_window_s`` ahead of our clock is refused, and the last stamps are persisted
so frames captured in an earlier run stay refused after a restart. Frames are parsed by a pymavlink
parser that has no key (it then leaves the signature block alone) and checked here on their raw bytes.

Key file: 32 raw bytes, or 64 hex characters (surrounding whitespace allowed), mode 0600 or
stricter. Make one with ``python -c "import secrets; print(secrets.token_hex(32))" > key; chmod 600 key``.
The key is never logged, printed or put in a ``repr``.

State file ``KEYFILE.<role>.timestamp`` (JSON, mode 0600, replaced atomically) holds our last outgoing
stamp and the last accepted stamp of every incoming stream; it is rewritten every
``persist_period_s`` and at ``close()``. It must be writable at start (else SigningError); a later
failed write is counted (``counts["state_write_errors"]``) and logged, and never stops the link.
One process per role (``KEYFILE.<role>.timestamp.lock`` is held while open), so a daemon and a
simulated vehicle on one machine can share one key file.
After an unclean stop (no ``close()``) all persisted stamps are moved forward by one persist period
plus a second, which covers frames sent between the last write and the crash.
"""
from __future__ import annotations

import fcntl
import hashlib
import hmac
import json
import logging
import os
import stat
import string
import struct
import time
from collections import Counter

MAVLINK_V2_MAGIC = 0xFD
IFLAG_SIGNED = 0x01
HEADER_LEN = 10
CRC_LEN = 2
SIGNATURE_BLOCK_LEN = 13
KEY_LEN = 32
SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
TS_PER_S = 100_000                 # signing time unit: 10 us
TS_MAX = (1 << 48) - 1

# Frames that may arrive unsigned while signing is required (the list; PX4 has its own, per version).
MSG_ID_HEARTBEAT = 0
MSG_ID_RADIO_STATUS = 109
ALLOWED_UNSIGNED = frozenset({MSG_ID_HEARTBEAT, MSG_ID_RADIO_STATUS})

# check_frame / Signing.admit outcomes. ACCEPT* let the frame through; everything else is a drop.
ACCEPTED = "accepted"                  # valid signature, new time stamp
ACCEPTED_UNSIGNED = "unsigned_allowed"  # unsigned, and allowed (HEARTBEAT/RADIO_STATUS, or not required)
UNSIGNED = "unsigned"                  # unsigned while signing is required
MALFORMED = "malformed"                # signed flag set but not a well-formed signed MAVLink 2 frame
BAD_SIGNATURE = "bad_signature"        # wrong key or altered bytes
REPLAYED = "replayed"                  # time stamp not newer than the stream's last accepted one
FUTURE = "future_timestamp"            # more than future_window_s ahead of our clock
STALE = "stale_new_stream"             # a stream never seen, stamped more than future_window_s in the past
DROP_REASONS = (UNSIGNED, MALFORMED, BAD_SIGNATURE, REPLAYED, FUTURE, STALE)
_TS = struct.Struct("<Q")
log = logging.getLogger("offboard.signing")


class SigningError(RuntimeError):
    """The key or state file is unusable (the message names the file), or signing is misused."""


def signing_time(unix_s: float) -> int:
    """Unix time in seconds -> MAVLink signing time (10 us units since 2015-01-01 UTC)."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * TS_PER_S))


def frame_signature(key: bytes, signed_part: bytes) -> bytes:
    """The 6-byte signature of ``signed_part`` = a signed frame without its last 6 bytes."""
    return hashlib.sha256(key + bytes(signed_part)).digest()[:6]


def is_signed(frame: bytes) -> bool:
    return len(frame) > 2 and frame[0] == MAVLINK_V2_MAGIC and bool(frame[2] & IFLAG_SIGNED)


def frame_ids(frame: bytes) -> tuple[int, int, int] | None:
    """(sysid, compid, msgid) of a MAVLink 1 or 2 frame; None if too short to say."""
    if len(frame) >= HEADER_LEN and frame[0] == MAVLINK_V2_MAGIC:
        return frame[5], frame[6], frame[7] | frame[8] << 8 | frame[9] << 16
    if len(frame) >= 6 and frame[0] == 0xFE:
        return frame[3], frame[4], frame[5]
    return None


def check_frame(frame: bytes, key: bytes, streams: dict, now_ts: int, window_ts: int) -> str:
    """Verify one signed MAVLink 2 frame (raw bytes, signature block included).

    ``streams`` maps (sysid, compid, link_id) -> last accepted time stamp and is updated only when
    the frame is accepted. ``now_ts``: our signing time; ``window_ts``: how far a stamp may be ahead
    of it, and how far behind it a stream we have never seen may start. Returns ACCEPTED or one of
    MALFORMED, BAD_SIGNATURE, FUTURE, REPLAYED, STALE (the signature is checked before any stamp).
    """
    if not is_signed(frame) or len(frame) != HEADER_LEN + frame[1] + CRC_LEN + SIGNATURE_BLOCK_LEN:
        return MALFORMED
    if not hmac.compare_digest(frame_signature(key, frame[:-6]), bytes(frame[-6:])):
        return BAD_SIGNATURE
    link_id = frame[-13]
    ts = _TS.unpack(bytes(frame[-12:-6]) + b"\0\0")[0]
    if ts > now_ts + window_ts:
        return FUTURE
    stream = (frame[5], frame[6], link_id)
    last = streams.get(stream)
    if last is None:
        if ts < now_ts - window_ts:
            return STALE
    elif ts <= last:
        return REPLAYED
    streams[stream] = ts
    return ACCEPTED


def load_key(path: str | os.PathLike) -> bytes:
    """Read a key file: 32 raw bytes or 64 hex characters; owner-only permissions required."""
    path = os.fspath(path)
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError as exc:
        raise SigningError(f"signing key file {path}: cannot open: {exc.strerror or exc}") from exc
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise SigningError(f"signing key file {path}: not a regular file")
        if st.st_mode & 0o077:
            raise SigningError(f"signing key file {path}: mode {stat.S_IMODE(st.st_mode):04o} lets group/others "
                               f"read it; must be 0600 or stricter (chmod 600 {path})")
        raw = os.read(fd, 4096)
    finally:
        os.close(fd)
    if len(raw) == KEY_LEN:
        key = raw
    else:
        text = raw.strip()
        if len(text) != 2 * KEY_LEN or any(chr(c) not in string.hexdigits for c in text):
            raise SigningError(f"signing key file {path}: must hold {KEY_LEN} raw bytes or {2 * KEY_LEN} hex "
                               f"characters, found {len(raw)} bytes of another form")
        key = bytes.fromhex(text.decode("ascii"))
    if key == bytes(KEY_LEN):
        raise SigningError(f"signing key file {path}: the key is all zeros (not a secret)")
    return key


class Signing:
    """Signing for one process (``role``): checks incoming frames, stamps outgoing ones, persists.

    ``admit(frame)`` -> an outcome (ACCEPTED / ACCEPTED_UNSIGNED let it through); ``counts`` counts
    every outcome. ``attach(mav, link_id)`` makes a pymavlink encoder sign what it packs, and
    ``pack(msg, mav)`` packs with a fresh time stamp (monotonic, >= max(now, last persisted + 1)).
    Never hand an attached encoder incoming bytes: parse with a key-less parser (see module doc).
    """

    def __init__(self, key_file: str | os.PathLike, role: str, *, require: bool = True,
                 future_window_s: float = 60.0, persist_period_s: float = 1.0, wall=time.time,
                 clock=time.monotonic):
        if not role or not all(c.isalnum() or c in "-_" for c in role):
            raise SigningError(f"signing role {role!r}: letters, digits, '-' and '_' only")
        if not future_window_s > 0 or not persist_period_s > 0:
            raise SigningError("signing: future_window_s and persist_period_s must be > 0")
        self.key_file = os.fspath(key_file)
        self._key = load_key(self.key_file)
        self.role = role
        self.require = require
        self.window_ts = int(future_window_s * TS_PER_S)
        self.persist_period_s = persist_period_s
        self.wall = wall
        self.clock = clock
        self.state_file = f"{self.key_file}.{role}.timestamp"
        self.counts: Counter = Counter()
        self.streams: dict[tuple[int, int, int], int] = {}
        self.last_out_ts = 0
        self._dirty = False
        self.last_error: str | None = None
        self._lock_fd = self._lock()
        try:
            self._load_state()
            self._persist(clean=False)  # fails loudly now if the folder is not writable
        except BaseException:
            os.close(self._lock_fd)
            raise
        self._next_persist = clock() + persist_period_s
        self.closed = False

    def __repr__(self) -> str:
        return f"Signing(key_file={self.key_file!r}, role={self.role!r}, require={self.require})"

    # ---------------------------------------------------------------- state file
    def _lock(self) -> int:
        path = self.state_file + ".lock"
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o600)
        except OSError as exc:
            raise SigningError(f"signing state lock {path}: cannot open: {exc.strerror or exc}") from exc
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            raise SigningError(f"signing state {self.state_file}: in use by another process (lock {path} held); "
                               "one process per key file and role") from exc
        return fd

    def _load_state(self) -> None:
        path = self.state_file
        try:
            with open(path) as f:
                text = f.read()
        except FileNotFoundError:
            return  # first run with this key file and role
        except OSError as exc:
            raise SigningError(f"signing state file {path}: cannot read: {exc.strerror or exc}") from exc
        try:
            d = json.loads(text)
            if d.get("format") != "mavlink-signing-state/1":
                raise ValueError(f"format {d.get('format')!r}, expected 'mavlink-signing-state/1'")
            clean = d["clean"]
            out = d["outgoing_ts"]
            streams = {}
            for k, v in d["streams"].items():
                s, c, lid = (int(p) for p in k.split("/"))
                if not (0 <= s < 256 and 0 <= c < 256 and 0 <= lid < 256 and isinstance(v, int) and 0 <= v <= TS_MAX):
                    raise ValueError(f"stream {k!r}: {v!r} out of range")
                streams[(s, c, lid)] = v
            if not isinstance(clean, bool) or not isinstance(out, int) or not 0 <= out <= TS_MAX:
                raise ValueError("clean must be true/false and outgoing_ts a 48-bit integer")
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise SigningError(f"signing state file {path}: unreadable ({exc}); it guards against replays, so "
                               "it is not ignored: restore it, or delete it knowingly") from exc
        # Unclean stop: frames may have gone out / been accepted after the last write.
        bump = 0 if clean else int((self.persist_period_s + 1.0) * TS_PER_S)
        self.last_out_ts = min(TS_MAX, out + bump)
        self.streams = {k: min(TS_MAX, v + bump) for k, v in streams.items()}
        self.counts["restored_streams"] = len(streams)
        if not clean:
            self.counts["restored_unclean"] = 1

    def _persist(self, clean: bool) -> None:
        d = {"format": "mavlink-signing-state/1", "clean": clean, "outgoing_ts": self.last_out_ts,
             "streams": {f"{s}/{c}/{lid}": v for (s, c, lid), v in sorted(self.streams.items())}}
        tmp = self.state_file + ".tmp"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                os.write(fd, json.dumps(d).encode())
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self.state_file)
        except OSError as exc:
            raise SigningError(f"signing state file {self.state_file}: cannot write: {exc.strerror or exc}") from exc
        self._dirty = False
        self.counts["state_writes"] += 1

    def _persist_or_report(self, clean: bool) -> None:
        """While running, a failed write must not stop the link (a vehicle may be in the air): it is
        counted (``state_write_errors``), kept in ``last_error`` and logged; the next write retries."""
        try:
            self._persist(clean)
        except SigningError as exc:
            self.counts["state_write_errors"] += 1
            self.last_error = str(exc)
            if self.counts["state_write_errors"] <= 3 or self.counts["state_write_errors"] % 100 == 0:
                log.error("%s (%d failed writes): after a restart, frames of this run may be accepted once",
                          exc, self.counts["state_write_errors"])

    def persist_if_due(self) -> None:
        now = self.clock()
        if self._dirty and now >= self._next_persist:
            self._next_persist = now + self.persist_period_s
            self._persist_or_report(clean=False)

    def close(self) -> None:
        if self.closed:
            return
        try:
            self._persist_or_report(clean=True)
        finally:
            self.closed = True
            os.close(self._lock_fd)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---------------------------------------------------------------- incoming
    def now_ts(self) -> int:
        return signing_time(self.wall())

    def admit(self, frame: bytes) -> str:
        """Outcome for one incoming frame (raw bytes as parsed); counted in ``counts``."""
        if is_signed(frame):
            outcome = check_frame(frame, self._key, self.streams, self.now_ts(), self.window_ts)
            if outcome == ACCEPTED:
                self._dirty = True
        elif frame[:1] == bytes([MAVLINK_V2_MAGIC]) and len(frame) > 2 and frame[2] & ~IFLAG_SIGNED & 0xFF:
            outcome = MALFORMED  # unknown incompat flags: not ours to interpret
        else:
            ids = frame_ids(frame)
            allowed = not self.require or (ids is not None and ids[2] in ALLOWED_UNSIGNED)
            outcome = ACCEPTED_UNSIGNED if allowed else UNSIGNED
        self.counts[outcome] += 1
        self.persist_if_due()
        return outcome

    # ---------------------------------------------------------------- outgoing
    def attach(self, mav, link_id: int) -> None:
        """Make pymavlink encoder ``mav`` sign every frame it packs, as link ``link_id``."""
        if not 0 <= link_id < 256:
            raise SigningError(f"signing: link_id {link_id} not in 0..255")
        mav.signing.secret_key = self._key
        mav.signing.sign_outgoing = True
        mav.signing.link_id = link_id
        mav.signing.allow_unsigned_callback = None

    def next_ts(self) -> int:
        ts = max(self.now_ts(), self.last_out_ts + 1)
        if ts > TS_MAX:
            raise SigningError("signing: time stamp exhausted (48 bits)")
        self.last_out_ts = ts
        self._dirty = True
        return ts

    def pack(self, msg, mav) -> bytes:
        """Pack ``msg`` with attached encoder ``mav``, stamped with ``next_ts()``."""
        if mav.signing.secret_key is not self._key:
            raise SigningError("signing: pack() with an encoder that was not attach()ed")
        mav.signing.timestamp = self.next_ts()
        buf = msg.pack(mav)
        self.counts["signed_out"] += 1
        self.persist_if_due()
        return buf
