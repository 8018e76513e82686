"""Outgoing periodic messages (PX4's mavlink streams): one ``Stream`` per message with its rate, and
the table the endpoint asks what is due at a sim time (docs/sim-bridge.md "Telemetry", "Lockstep").
"""
from __future__ import annotations

import math

from sim_bridge.config import DEFAULT_STREAMS_HZ
from sim_bridge.mavlink import mavlink
from sim_bridge.telemetry import STREAMED

STEP_STREAMS = ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED", "ODOMETRY")  # sent after every lockstep, in order


def steps_before_due(t_due_s: float, t_s: float, dt_s: float, left: int) -> int:
    """Inside a lockstep step with ``left`` physics steps to go: how many to run before a stream due
    at ``t_due_s`` is built (the first physics step at or after its time), or 0 when it falls at or
    after the step's end (the end sends it)."""
    k = math.ceil((t_due_s - t_s) / dt_s - 1e-6)
    if k >= left or k < 1 and left == 1:
        return 0
    return max(k, 1)


def next_due_s(streams) -> float:
    """When the first of ``streams`` (Stream objects) falls due again (inf: all off)."""
    return min((st.next_s for st in streams if st.interval_s > 0.0), default=math.inf)


class Stream:
    """One outgoing periodic message: rate in Hz (0 = off), ``update(now_s)`` says if it is due."""

    def __init__(self, name: str, msg_id: int, rate_hz: float, build):
        self.name = name
        self.msg_id = msg_id
        self.default_hz = rate_hz
        self.interval_s = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.next_s = 0.0
        self.last_step = -1
        self.build = build

    def sent_at_step_end(self, now_s: float) -> None:
        """A lockstep step's end sent it: next due one interval later (so a step no longer than
        the interval has none inside)."""
        self.next_s = now_s + self.interval_s

    def set_interval(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self.next_s = 0.0

    def update(self, now_s: float, step: int | None = None) -> bool:
        """``step``: the physics step of the state a message would carry; a stream already sent
        with that state waits for the next one (a rate above the physics rate is capped at it)."""
        if self.interval_s <= 0.0 or now_s + 1e-9 < self.next_s:
            return False
        if step is not None:
            if step == self.last_step:
                return False
            self.last_step = step
        self.next_s = max(self.next_s + self.interval_s, now_s - self.interval_s)
        return True


class StreamTable:
    """Every stream of ``Telemetry`` at its configured rate (``streams_hz`` over PX4's defaults)."""

    def __init__(self, telemetry, streams_hz: dict):
        rates = {**DEFAULT_STREAMS_HZ, **streams_hz}
        self.by_name: dict[str, Stream] = {
            name: Stream(name, getattr(mavlink, f"MAVLINK_MSG_ID_{name}"), rates[name], telemetry.builder(name))
            for name in STREAMED}
        self.by_id = {s.msg_id: s for s in self.by_name.values()}
        self._autopilot_version = telemetry.autopilot_version

    def due(self, now_s: float, lockstep_step: bool = False, step: int | None = None) -> list:
        """Messages due at ``now_s`` (``step``: see ``Stream.update``); after a lockstep step the step
        streams follow, always, in STEP_STREAMS order (ODOMETRY last: it marks the end of the step),
        and each is next due one interval later (``Stream.sent_at_step_end``)."""
        out = [s.build() for s in self.by_name.values()
               if not (lockstep_step and s.name in STEP_STREAMS) and s.update(now_s, step)]
        if lockstep_step:
            for name in STEP_STREAMS:
                st = self.by_name[name]
                st.sent_at_step_end(now_s)
                out.append(st.build())
        return out

    def next_step_stream_s(self) -> float:
        """When the first step stream falls due again (inf: all off)."""
        return next_due_s(self.by_name[n] for n in STEP_STREAMS)

    def step_streams_inside(self, now_s: float) -> list:
        """Inside a lockstep step: the step streams due at ``now_s`` at their own rates (a vehicle
        streams its state at its rates whatever its client's period), in STEP_STREAMS order."""
        return [self.by_name[n].build() for n in STEP_STREAMS if self.by_name[n].update(now_s)]

    def next_due_s(self, step: int) -> float:
        """The earliest time a stream not yet sent with physics step ``step``'s state is due (inf
        when none: the next step is the next event)."""
        return min((st.next_s for st in self.by_name.values() if st.interval_s > 0.0 and st.last_step != step),
                   default=math.inf)

    def idle_repeat(self) -> list:
        """While lockstep time is frozen: HEARTBEAT and the step streams again, same time stamps."""
        return [self.by_name[name].build() for name in ("HEARTBEAT",) + STEP_STREAMS]

    def set_message_interval(self, msg_id: float, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL; False (FAILED) for HEARTBEAT (fixed at 1 Hz), a message without
        a stream or a message id that is not a whole number (PX4 mavlink_receiver.cpp)."""
        whole = math.isfinite(msg_id) and 0 <= msg_id < 1 << 24 and msg_id == int(msg_id)
        s = self.by_id.get(int(msg_id)) if whole else None
        if s is None or not math.isfinite(interval_us) or s.name == "HEARTBEAT":
            return False
        if interval_us < 0:
            s.set_interval(0.0)
        elif interval_us == 0:
            s.set_interval(1.0 / s.default_hz if s.default_hz > 0 else 0.0)
        else:
            s.set_interval(max(interval_us * 1e-6, 1e-3))
        return True

    def one_shot(self, msg_id: float):
        """MAV_CMD_REQUEST_MESSAGE: the builder of AUTOPILOT_VERSION or of any streamed message, else None."""
        mid = int(msg_id) if math.isfinite(msg_id) and 0 <= msg_id < 1 << 24 else -1
        if mid == mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION:
            return self._autopilot_version
        s = self.by_id.get(mid)
        return None if s is None else s.build
