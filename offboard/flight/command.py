"""The MPC's command for one tick, and the reliability tests' fault injection (``testing:``)."""
from __future__ import annotations

import logging

import numpy as np

from offboard.control.ground import TOUCHDOWN_HEIGHT_M, resting_on_start_ground


class FaultInjector:
    """``testing:`` in daemon.yaml (docs/reliability.md): NaN commands and reported solver
    failures on a seeded random fraction of the ticks, and one stall of the loop."""

    def __init__(self, testing, stats, sleep):
        self.cfg = testing
        self.stats = stats
        self.sleep = sleep
        self._rng = np.random.default_rng(testing.seed)
        self._stalled = False

    def corrupt(self, u, solve_failed: bool):
        """(u, solve_failed) after injection."""
        if not self.cfg.enabled:
            return u, solve_failed
        roll = self._rng.random()
        if roll < self.cfg.solver_nan_fraction:
            self.stats.injected["non_finite"] += 1
            return np.full(4, np.nan), solve_failed
        if roll < self.cfg.solver_nan_fraction + self.cfg.solver_fail_fraction:
            self.stats.injected["solver_failure"] += 1
            return u, True
        return u, solve_failed

    def stall_due(self, t_m: float | None) -> bool:
        """Once, at mission time ``stall_at_s`` (None before the mission's first tick)."""
        at = self.cfg.stall_at_s
        if at is None or self._stalled or t_m is None or t_m < at:
            return False
        self._stalled = True
        return True

    def stall(self) -> None:
        self.sleep(self.cfg.stall_s)


class CommandStage:
    """Runs the MPC on a state the guard may pass: estimator inputs, the interface's ground rule,
    solve statistics; a failed or raising solve resets the MPC (the guard then hovers). After the
    touchdown of a landing (``arm_touchdown``) the rotors idle: ``touched_down``, no more solves."""

    def __init__(self, mpc, sender, feed, stats, event):
        self.mpc, self.sender, self.feed, self.stats = mpc, sender, feed, stats
        self.event = event
        self.touchdown_s = None     # mission time from which a resting vehicle has landed (None: never)
        self.touched_down = False

    def arm_touchdown(self, touchdown_s: float | None) -> None:
        """At the mission's first tick: ``control.ground.touchdown_time_s`` of the reference when the
        vehicle starts on the ground (ON_GROUND), else None (a mission started in the air never idles)."""
        self.touchdown_s = touchdown_s
        self.touched_down = False

    def compute(self, x, t_m: float, z0_m):
        """(u, MPC step result or None, solve_failed)."""
        mpc, st = self.mpc, self.stats
        u = r = None
        solve_failed = False
        if self.touched_down or (self.touchdown_s is not None and t_m >= self.touchdown_s
                                 and resting_on_start_ground(x, z0_m, TOUCHDOWN_HEIGHT_M)):
            if not self.touched_down:
                self.touched_down = True
                self.event(f"touchdown at mission time {t_m:.2f} s: rotors idle for the rest of the mission")
            return np.full(4, self.sender.params.u_min), None, False
        try:
            est = mpc.estimator
            if est is not None:
                est.airborne = not self.feed.resting(x)
            r = mpc.step(x, t_m, state_time_s=self.feed.sample_time_m() if est is not None else None)
            u = r.u
            u_ground = self.sender.ground_input(r.u, x, z0_m)
            if u_ground is not None:
                # applied as such (the estimator sees it); the plan, whose rotation did not happen, is
                # forgotten: the next tick re-plans from the measured state
                u = u_ground
                mpc.replace_applied(u)
                mpc.reset()
            if est is not None:
                self.feed.check_ranges()
            if r.solve is not None:
                st.solves += 1
                st.last_solve_ms = r.solve.solve_time_s * 1e3
                solve_failed = r.solve.failed
                if solve_failed:
                    st.solver_failures += 1
                    mpc.reset()
            if r.clip_amount > 0:
                st.clipped += 1
        except (ValueError, FloatingPointError) as exc:
            solve_failed = True
            st.solver_failures += 1
            self.event(f"MPC raised: {exc}", logging.WARNING)
            mpc.reset()
        return u, r, solve_failed
