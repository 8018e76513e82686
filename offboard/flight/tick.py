"""One tick from the newest state to what goes out: the estimate gates, the MPC's command, fault
injection, the decision core, the setpoint (or none) and what the MPC learns was applied.

Shared by the daemon's ``Flight`` and campaign direct mode (``offboard/campaign/direct.py``), so
that a campaign flight is the daemon's flight on an in-process vehicle. No I/O of its own: the
sender sends, ``clock()`` is the link's clock, ``tel`` the link's telemetry record.
"""
from __future__ import annotations

import numpy as np

from offboard.flight.core import TickInputs
from offboard.flight.errors import FlightAborted
from offboard.guard import Action


class TickLogic:
    def __init__(self, watch, command, faults, core, sender, guard, estimator_feed, mpc,
                 stale_state_s: float, period_s: float, event):
        self.watch, self.command, self.faults, self.core = watch, command, faults, core
        self.sender, self.guard, self.estimator_feed, self.mpc = sender, guard, estimator_feed, mpc
        self.stale_state_s = stale_state_s
        self.period_s = period_s
        self.event = event

    def decide(self, x, age_s: float, fresh: bool, now_s: float, t_m: float, tick_start_s: float, z0_m,
               clock, tel):
        """(decision, state in the mission frame, u, MPC step result); its events are emitted,
        an abort raises FlightAborted."""
        estimate, reset = self.watch.update(x, fresh)
        x = self.watch.in_mission_frame(x)
        u = r = None
        solve_failed = False
        if estimate is None and reset is None and x is not None and np.all(np.isfinite(x)) \
                and age_s <= self.stale_state_s:
            u, r, solve_failed = self.command.compute(x, t_m, z0_m)
            u, solve_failed = self.faults.corrupt(u, solve_failed)
        d = self.core.decide(TickInputs(now_s, age_s, x, u, solve_failed, estimate, reset, tick_start_s, clock(),
                                        tel.heartbeat_s, tel.mode))
        for text, level in d.events:
            self.event(text, level)
        if d.abort is not None:
            raise FlightAborted(d.abort)
        return d, x, u, r

    def act(self, action: Action, x, u, r, t_m: float) -> str:
        """Send what the decision says; the MPC learns what was applied instead of its command.
        Returns the log's action: the decision's, "idle" after touchdown, "hover" when the encoder
        refused the MPC's command."""
        mpc = self.mpc
        if action is Action.PASS and self.command.touched_down:
            self.sender.send_idle(x)   # landed: zero thrust, level, no rates (no solve ran)
            return "idle"
        if action is Action.PASS:
            if not self.sender.send_command(u, lambda: mpc.rate_target(t_m, self.period_s)):
                # the encoder refused the command (out of range: a diverged plan): the guard's hover
                # goes out instead of nothing (silence ends in PX4's offboard-loss failsafe), and the
                # plan is forgotten
                mpc.rate_command_not_sent()
                self.sender.stats.commands_refused += 1
                self._hover(x, r, t_m)
                mpc.reset()
                return Action.HOVER.value
        elif action is Action.HOVER:
            self._hover(x, r, t_m)
        elif action is Action.FALLBACK:
            if r is not None:
                mpc.discard_applied()
            raise FlightAborted(f"guard fallback: {self.guard.fallback_reason}")
        elif r is not None:  # SILENT: nothing went out on a stale state; the previous input keeps acting
            mpc.discard_applied()
        return action.value

    def _hover(self, x, r, t_m: float) -> None:
        """The guard's hover command goes out; the MPC's rate record and the estimator learn it."""
        mpc = self.mpc
        sent_u = self.sender.send_hover(self.guard, x, lambda rates_frd: mpc.rate_command_replaced(t_m, rates_frd))
        self.estimator_feed.note_applied(r, t_m, sent_u)
