"""A .tlog writer for both directions: 8-byte big-endian microseconds since the epoch, then the
raw MAVLink frame (the format pymavlink's mavlogdump.py and MAVExplorer read).

pymavlink's own ``setup_logfile`` writes nothing on UDP links and never logs outgoing frames, so the
link calls ``write`` for every frame it sends and receives. Data is flushed every ``flush_s`` and
fsynced on close, so a crash loses at most the last interval.
"""
from __future__ import annotations

import os
import struct
import time

_STAMP = struct.Struct(">Q")


class TlogWriter:
    def __init__(self, path: str | os.PathLike, flush_s: float = 0.5, wall=time.time, clock=time.monotonic):
        self.path = os.fspath(path)
        self._f = open(self.path, "ab")
        self._wall = wall
        self._clock = clock
        self._flush_s = flush_s
        self._last_flush = clock()
        self.frames = 0
        self.bytes = 0
        self.errors = 0
        self.last_error: str | None = None

    def write(self, frame: bytes) -> None:
        if self._f is None:
            return
        try:
            self._f.write(_STAMP.pack(int(self._wall() * 1e6)) + bytes(frame))
            self.frames += 1
            self.bytes += 8 + len(frame)
            now = self._clock()
            if now - self._last_flush >= self._flush_s:
                self._f.flush()
                self._last_flush = now
        except OSError as exc:  # disk trouble: count and report; control must go on
            self.errors += 1
            self.last_error = f"{self.path}: {exc.strerror or exc}"

    def close(self) -> None:
        if self._f is None:
            return
        f, self._f = self._f, None
        try:
            f.flush()
            os.fsync(f.fileno())
        except OSError as exc:
            self.errors += 1
            self.last_error = f"{self.path}: {exc.strerror or exc}"
        try:
            f.close()  # flushes what is left again: on a full disk that fails too
        except OSError as exc:
            self.errors += 1
            self.last_error = f"{self.path}: {exc.strerror or exc}"
