"""Tick timing: the real-time schedule (pure, times passed in) and the wait for a tick over the link.

Real time: ticks keep a fixed grid (next += period), but a tick may start up to half a period early
when a state not yet used arrives, so that the setpoint answers the newest state at once (latency =
compute time, not the phase between two clocks). A state that arrived before that window does not
start the tick when the next one is expected before the grid instant (the stream's interval,
measured): with telemetry at twice the tick rate the tick would otherwise lock to the window's
opening and answer a state as old as the phase between the two clocks (0-5 ms at 100 Hz). A tick
more than one period late is an overrun: the grid skips the missed ticks and keeps the rate.
Lockstep: one tick per new vehicle time step.
"""
from __future__ import annotations

from offboard.flight.errors import FlightAborted

MAX_POLL_S = 0.05  # longest single link poll while waiting


class TickSchedule:
    def __init__(self, period_s: float):
        self.period_s = float(period_s)
        self.next_tick_s: float | None = None
        self.worst_late_s = 0.0  # the latest a tick started after its grid instant
        self._arrival_s: float | None = None   # the newest state's arrival seen
        self.stream_interval_s: float | None = None   # states' inter-arrival time (smoothed)

    def restart(self) -> None:
        """A new schedule starts with the next tick (the mission's own)."""
        self.next_tick_s = None
        self.worst_late_s = 0.0

    def due(self, now_s: float, fresh: bool, arrived_s: float | None = None) -> bool:
        """``fresh``: a state not yet answered; ``arrived_s``: when the newest state arrived (our clock)."""
        if self.next_tick_s is None:
            self.next_tick_s = now_s
        if arrived_s is not None and arrived_s != self._arrival_s:
            if self._arrival_s is not None and arrived_s > self._arrival_s:
                dt = arrived_s - self._arrival_s
                self.stream_interval_s = dt if self.stream_interval_s is None else 0.9 * self.stream_interval_s + 0.1 * dt
            self._arrival_s = arrived_s
        if now_s >= self.next_tick_s:
            return True
        window = self.next_tick_s - 0.5 * self.period_s
        if not fresh or now_s < window:
            return False
        if arrived_s is None or arrived_s >= window or self.stream_interval_s is None:
            return True
        return arrived_s + self.stream_interval_s > self.next_tick_s  # else the next one comes in time

    def poll_s(self, now_s: float) -> float:
        """How long to poll the link before the tick may be due (early window or deadline)."""
        window = self.next_tick_s - 0.5 * self.period_s
        return min((window if now_s < window else self.next_tick_s) - now_s, MAX_POLL_S)

    def start(self, now_s: float) -> bool:
        """A tick starts at ``now_s``: advance the grid; True when it is an overrun."""
        self.worst_late_s = max(self.worst_late_s, now_s - self.next_tick_s)
        if now_s - self.next_tick_s > self.period_s:
            self.next_tick_s = now_s + self.period_s
            return True
        self.next_tick_s += self.period_s
        return False

    def stream_due(self, now_s: float) -> bool:
        """Between ticks (ACK waits, the hand-over): one setpoint per period, from ``now_s`` on."""
        if self.next_tick_s is None or now_s >= self.next_tick_s:
            self.next_tick_s = now_s + self.period_s
            return True
        return False


class Pacer:
    """At most one event per ``interval_s`` of ``now_s``."""

    def __init__(self, interval_s: float):
        self.interval_s = float(interval_s)
        self.last_s = -float("inf")

    def due(self, now_s: float) -> bool:
        if now_s - self.last_s >= self.interval_s:
            self.last_s = now_s
            return True
        return False


def lockstep_timeout_s(period_s: float) -> float:
    return max(2.0, 10 * period_s)


class TickWaiter:
    """Blocks until the next tick is due (real time) or a new state arrived (lockstep), keeping the
    link's heartbeat going. ``clock``: the wall clock of the lockstep timeout."""

    def __init__(self, link, feed, schedule: TickSchedule, lockstep: bool, clock, stats):
        self.link, self.feed, self.schedule = link, feed, schedule
        self.lockstep = lockstep
        self.clock = clock
        self.stats = stats

    def wait(self) -> None:
        if self.lockstep:
            self._wait_step()
        else:
            self._wait_due()

    def _wait_step(self) -> None:
        link = self.link
        timeout_s = lockstep_timeout_s(self.schedule.period_s)
        deadline = self.clock() + timeout_s
        while not self.feed.newer_than_used():
            link.heartbeat_if_due()
            if self.clock() > deadline:
                raise FlightAborted(f"lockstep: no new telemetry step within {timeout_s:.1f} s")
            link.poll(MAX_POLL_S)

    def _wait_due(self) -> None:
        link, sched = self.link, self.schedule
        while True:
            link.heartbeat_if_due()
            now = link.clock()
            if sched.due(now, self.feed.fresh(), link.tel.x_received_s):
                break
            link.poll(sched.poll_s(now))
        link.poll(0.0)
        if sched.start(now):
            self.stats.overruns += 1
