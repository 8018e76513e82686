"""The newest vehicle state as the link holds it, its age, and the flight's clock."""
from __future__ import annotations


class StateFeed:
    """``now_s()``: lockstep: the vehicle's time; real time: the link's monotonic clock. A state is
    *fresh* until a setpoint answered it (``mark_used``): no state is answered twice.

    Lockstep: the vehicle's time moves only when a setpoint answers its step, so a step whose ODOMETRY
    the link refused (bad numbers, a singular attitude) is a step all the same: it is answered from the
    last good state, aged by the vehicle time since it, as real time would (before, the daemon waited
    for a good sample that the waiting vehicle never sent, and after the sim's 1 s idle the silence
    guard ended the flight)."""

    def __init__(self, link, lockstep: bool):
        self.link = link
        self.lockstep = lockstep
        self.last_used_usec = -1   # vehicle time stamp of the last state a setpoint answered

    def _step_usec(self) -> int:
        """Lockstep: the vehicle time of its newest step (a good state or a refused one)."""
        tel = self.link.tel
        return max(tel.x_time_usec, tel.refused_time_usec)

    def now_s(self) -> float:
        return self._step_usec() * 1e-6 if self.lockstep else self.link.clock()

    def state(self):
        """(state, age in s). In lockstep the vehicle's time stands still until we answer, so the
        newest state is current by construction (age 0, or the vehicle time since it when newer steps
        were refused); a stalled vehicle shows in the tick wait."""
        tel = self.link.tel
        if self.lockstep and tel.x is not None:
            return tel.x, max(0, self._step_usec() - tel.x_time_usec) * 1e-6
        return tel.x, self.link.clock() - tel.x_received_s + tel.x_backlog_s

    def fresh(self) -> bool:
        tel = self.link.tel
        return tel.x is not None and tel.x_time_usec > self.last_used_usec

    def newer_than_used(self) -> bool:
        """A newer step than the last answered one (lockstep's step signal; refused steps count)."""
        return self._step_usec() > self.last_used_usec

    def mark_used(self) -> None:
        self.last_used_usec = self._step_usec() if self.lockstep else self.link.tel.x_time_usec
