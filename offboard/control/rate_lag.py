"""How late the vehicle's body rates follow the rates commanded (``attitude_rate`` interface).

PX4's rate loop, the ESCs and the motors turn a body-rate setpoint into body rates some tens of
milliseconds later; a setpoint that asks for the plan's rates "now" is then always late, and the
vehicle lags its plan (a helix on an X quad with PX4-like rate gains: 6 mm at 50 Hz, 70 mm at
100 Hz when the setpoint is the plan one period ahead; docs/solver.md "Rate setpoint lead").

``RateLagIdentifier`` measures the lag on the flight itself, per body axis: every candidate lag d in
0, step, ..., max_s is scored by how well the command that was in force at t - d predicts the body
rates measured at t (squared error, exponentially averaged over ``average_time_s``); the lag in
use moves to the best candidate once the scores hold a quarter of that time and the best beats the
one in use by 10 % (no switching on noise, none without excitation). The MPC then asks for the
plan's rates at t + period / 2 + lag (the middle of the period the setpoint is held), each body axis
with its own lag. Until a lag is identified (and with ``identify: false``) the lag is taken as half a
period: the setpoint is the plan one period ahead, as before this module.
Preallocated; no arrays are allocated per sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from offboard.config import setting

RING = 64          # commands kept (64 ticks: 0.64 s at 100 Hz, more than any candidate lag)
HYSTERESIS = 0.1   # the best candidate must beat the lag in use by this fraction


@dataclass(frozen=True)
class RateLagConfig:
    """controller.yaml ``rate_lag:`` (keys relative to it)."""
    identify: bool = setting(True)  # false: the lag stays half a control period (the plan one period ahead)
    max_s: float = setting(0.1, lo=0.0, hi=0.5)          # largest candidate lag
    step_s: float = setting(0.005, lo=0.001, hi=0.1)     # candidate spacing
    average_time_s: float = setting(2.0, lo=0.1, hi=60.0)  # squared errors averaged over this time

    @staticmethod
    def config_checks(v: dict, fields) -> None:
        if v["step_s"] > v["max_s"] > 0.0:
            raise fields.error("step_s", f"step_s {v['step_s']} is larger than max_s {v['max_s']}")


class RateLagIdentifier:
    """Commands in (``record``), measured rates in (``update``), the lag per body axis out
    (``lag_s``: roll, pitch, yaw; PX4's yaw rate loop is slower than roll/pitch, an X frame's roll
    and pitch may differ). Times are one clock (the flight's); rates in one body frame (the paper's)."""

    def __init__(self, config: RateLagConfig):
        self.config = config
        n = int(round(config.max_s / config.step_s)) + 1
        self.candidates_s = np.array([k * config.step_s for k in range(n)])
        self._t = np.full(RING, -math.inf)
        self._w = np.zeros((RING, 3))
        self._J = np.zeros((3, n))
        self.reset()

    def reset(self) -> None:
        self._t[:] = -math.inf
        self._head = -1            # index of the newest command
        self._count = 0
        self._J[:] = 0.0
        self._age_s = 0.0
        self._t_prev = None
        self.lag_s: list[float | None] = [None, None, None]  # None: not identified (half a period)
        self._cur = [-1, -1, -1]
        self.samples = 0

    def lead_s(self, period_s: float) -> np.ndarray:
        """How far ahead of now the plan's rates are asked for, per axis: the middle of the held
        period plus the lag (half a period until one is identified)."""
        return np.array(self.leads_s(period_s))

    def leads_s(self, period_s: float) -> tuple[float, float, float]:
        """``lead_s`` as a tuple of floats (no array: the MPC asks every tick)."""
        half = 0.5 * period_s
        l0, l1, l2 = self.lag_s
        return (half + (half if l0 is None else l0), half + (half if l1 is None else l1),
                half + (half if l2 is None else l2))

    def record(self, t_s: float, body_rate_rad_s) -> None:
        """The rates commanded at t_s (they hold until the next command)."""
        if not math.isfinite(t_s) or (self._count and t_s < self._t[self._head]):
            return
        self._head = (self._head + 1) % RING
        self._t[self._head] = t_s
        w = self._w[self._head]
        w[0], w[1], w[2] = body_rate_rad_s[0], body_rate_rad_s[1], body_rate_rad_s[2]
        self._count = min(self._count + 1, RING)

    def discard_last(self) -> None:
        """The last recorded command was not sent (the one before keeps acting)."""
        if self._count:
            self._t[self._head] = -math.inf
            self._head = (self._head - 1) % RING
            self._count -= 1

    def _command_at(self, t_s: float) -> int:
        """Ring index of the command in force at t_s, -1 if none is known that early."""
        i = self._head
        for _ in range(self._count):
            if self._t[i] <= t_s:
                return i
            i = (i - 1) % RING
        return -1

    def update(self, t_s: float, body_rate_rad_s) -> None:
        """Body rates measured at t_s: score every candidate lag on every axis."""
        if not self.config.identify or self._count == 0:
            return
        if self._t_prev is not None and t_s <= self._t_prev:
            return
        w = (float(body_rate_rad_s[0]), float(body_rate_rad_s[1]), float(body_rate_rad_s[2]))
        if not all(math.isfinite(v) for v in w):
            return
        cand = self.candidates_s
        if self._command_at(t_s - cand[-1]) < 0:  # the largest lag reaches before the first command
            self._t_prev = t_s
            return
        dt = 0.0 if self._t_prev is None else t_s - self._t_prev
        self._t_prev = t_s
        a = 1.0 - math.exp(-dt / self.config.average_time_s) if dt > 0.0 else 1.0 / len(cand)
        J = self._J
        for k in range(len(cand)):
            c = self._w[self._command_at(t_s - cand[k])]
            for ax in range(3):
                J[ax, k] += a * ((w[ax] - c[ax]) ** 2 - J[ax, k])
        self.samples += 1
        self._age_s += dt
        if self._age_s < 0.25 * self.config.average_time_s:
            return
        for ax in range(3):
            self._choose(ax, J[ax])

    def _choose(self, ax: int, Ja: np.ndarray) -> None:
        """The candidates within HYSTERESIS of the best one around it are ties (the lag is only
        known to lie among them: with telemetry and commands every 0.1 s, all lags below 0.1 s
        predict alike): the lag is the middle of that run. It moves only once the lag in use has
        left the run; nothing is chosen while no candidate stands out (no excitation)."""
        best = int(np.argmin(Ja))
        tie = (1.0 + HYSTERESIS) * Ja[best]
        lo = hi = best
        while lo > 0 and Ja[lo - 1] <= tie:
            lo -= 1
        while hi < len(Ja) - 1 and Ja[hi + 1] <= tie:
            hi += 1
        cur = self._cur[ax]
        if cur < 0:
            if Ja[best] >= (1.0 - HYSTERESIS) * float(np.max(Ja)):
                return
        elif lo <= cur <= hi:
            return
        mid = (lo + hi) // 2
        self._cur[ax] = mid
        self.lag_s[ax] = float(self.candidates_s[mid])
