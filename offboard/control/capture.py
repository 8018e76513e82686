"""Stiffer position weights once the vehicle is on its reference (``tracking:`` in controller.yaml).

The paper's Table 1 position loop is soft (about 18 cm of error per newton of force the estimator
has not caught yet): under gusts it leaves 1-1.5 cm. A stiffer loop tracks better, but flying it
into a start offset (the paper helix starts 1.41 m from the vehicle) saturates the rotors, tilts
past 60 degrees and crashes. So the MPC plans with the paper's weights while it acquires the
reference and switches to the stiff ones once the position error has stayed below
``capture_error_m`` for ``capture_time_s``; it goes back to the paper's weights when the error grows
past ``release_error_m`` (hysteresis: the switch cannot chatter). The stiff weights need the
plan-plus-feedback ticks between re-plans and on the disturbance estimator's corrected model (with
``estimation.enabled: false`` they are never used: 50 ms of motor lag then made the stiff loop
oscillate, 365 mm on the helix with the actuator interface); they are used only while the MPC is stepped at
``min_rate_hz`` or faster (measured tick interval; at 10 Hz, one tick per re-plan, the stiff loop
crashed 4 % of the robustness campaign's flights during tracking: docs/solver.md "Tracking weights").
Time is the caller's (the MPC's reference time): no clock is read here.
"""
from __future__ import annotations

from dataclasses import dataclass

from offboard.config import setting


@dataclass(frozen=True)
class TrackingConfig:
    """controller.yaml ``tracking:`` (keys relative to it)."""
    enabled: bool = setting(True)
    position_weight_scale: float = setting(10.0, lo=1.0, hi=1000.0)   # x Q's position and velocity entries
    capture_error_m: float = setting(0.05, lo=0.0, lo_open=True, hi=10.0)
    capture_time_s: float = setting(1.0, lo=0.0, hi=60.0)
    release_error_m: float = setting(0.3, lo="capture_error_m", lo_open=True, hi=100.0)
    min_rate_hz: float = setting(40.0, lo=0.0, hi=10000.0)          # slower ticks: the paper's weights


class CaptureSchedule:
    """Acquire with the paper's weights, track with the stiff ones (module docstring)."""

    def __init__(self, config: TrackingConfig):
        self.config = config
        self.stiff = False
        self.captures = 0             # switches to the stiff weights
        self.releases = 0             # switches back
        self.replans = 0              # updates (one per re-plan) ...
        self.stiff_replans = 0        # ... and those planned with the stiff weights
        self.first_capture_s: float | None = None
        self._below_since_s: float | None = None

    def reset(self) -> None:
        self.stiff = False
        self._below_since_s = None

    def update(self, t_s: float, position_error_m: float, tick_s: float | None) -> bool:
        """The weights to plan with at t_s (True: stiff) from the current position error and the
        measured tick interval (None: not known yet)."""
        c = self.config
        if not c.enabled:
            return False
        self.replans += 1
        stiff = self._update(t_s, position_error_m, tick_s)
        self.stiff_replans += stiff
        return stiff

    def _update(self, t_s: float, position_error_m: float, tick_s: float | None) -> bool:
        c = self.config
        fast = tick_s is not None and tick_s * c.min_rate_hz <= 1.0 + 1e-9
        if self.stiff:
            if not (position_error_m <= c.release_error_m and fast):  # NaN releases too
                self.stiff = False
                self.releases += 1
                self._below_since_s = None
            return self.stiff
        if fast and position_error_m < c.capture_error_m:
            if self._below_since_s is None or t_s < self._below_since_s:
                self._below_since_s = t_s
            if t_s - self._below_since_s >= c.capture_time_s:
                self.stiff = True
                self.captures += 1
                if self.first_capture_s is None:
                    self.first_capture_s = t_s
        else:
            self._below_since_s = None
        return self.stiff

    def summary(self) -> dict:
        """summary.json's ``tracking`` block."""
        return {"enabled": self.config.enabled, "captures": self.captures, "releases": self.releases,
                "first_capture_s": None if self.first_capture_s is None else round(self.first_capture_s, 3),
                "stiff_replan_fraction": round(self.stiff_replans / self.replans, 4) if self.replans else 0.0}
