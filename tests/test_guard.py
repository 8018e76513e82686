"""The guard: decisions for each fault, hover commands that really level the vehicle."""
import numpy as np
import pytest

from offboard.geofence import Geofence
from offboard.guard import Action, Guard, GuardConfig
from offboard.model.dynamics import Model
from offboard.model.params import NX


@pytest.fixture
def guard(params):
    return Guard(GuardConfig(hover_timeout_s=1.0), params,
                 Geofence(north_min_m=-5, north_max_m=5, east_min_m=-5, east_max_m=5, up_min_m=0, up_max_m=10))


def test_pass_and_each_fault(guard, params):
    x = np.zeros(NX)
    x[2] = 2.0
    u = np.full(4, params.u_hover)
    assert guard.decide(0.0, 0.01, x, u, False) is Action.PASS
    assert guard.decide(0.1, 0.5, x, u, False) is Action.SILENT            # stale state
    assert guard.decide(0.2, 0.01, None, u, False) is Action.SILENT        # no state
    bad = x.copy()
    bad[4] = np.nan
    assert guard.decide(0.3, 0.01, bad, u, False) is Action.SILENT         # non-finite state
    assert guard.decide(0.4, 0.01, x, np.array([np.nan, 1, 1, 1]), False) is Action.HOVER
    assert guard.decide(0.5, 0.01, x, u + 10.0, False) is Action.HOVER     # out of bounds
    assert guard.decide(0.6, 0.01, x, u, True) is Action.HOVER             # solver failure
    assert guard.decide(0.7, 0.01, x, u, False) is Action.PASS             # recovered: timer resets
    for t in np.arange(1.0, 2.05, 0.1):
        a = guard.decide(t, 0.01, x, u, True)
    assert a is Action.FALLBACK and "more than 1.0 s" in guard.fallback_reason
    assert guard.decide(3.0, 0.01, x, u, False) is Action.FALLBACK         # latched
    assert guard.faults["stale_state"] == 2 and guard.faults["solver_failure"] >= 10


def test_geofence_breach_falls_back_at_once(guard, params):
    x = np.zeros(NX)
    x[0] = 5.4  # inside the 0.5 m margin
    assert guard.decide(0.0, 0.0, x, np.full(4, params.u_hover), False) is Action.PASS
    x[0] = 5.6
    assert guard.decide(0.1, 0.0, x, np.full(4, params.u_hover), False) is Action.FALLBACK
    assert "geofence" in guard.fallback_reason


def test_daemon_fence_and_mission_fence_intersect(params):
    g = Guard(GuardConfig(), params, Geofence(north_max_m=3.0))
    assert g.fence.north_max_m == 3.0 and g.fence.north_min_m == -50.0


def test_hover_command_levels_the_vehicle(guard, params):
    """From 0.4 rad roll and 0.3 rad pitch, the guard's own command brings the vehicle level
    within 2 s and stops the fall (closed loop on the paper's model)."""
    m = Model(params, 0.01)
    x = np.zeros(NX)
    x[2] = 5.0
    x[6], x[7], x[9] = 0.4, -0.3, 1.0
    for _ in range(200):
        x = m.step(x, guard.hover_u(x))
    assert abs(x[6]) < 0.02 and abs(x[7]) < 0.02 and abs(x[9]) < 0.05
    assert abs(x[5]) < 0.5  # vertical speed small: thrust compensates the tilt


def test_hover_rates_point_back_to_level(guard, params):
    x = np.zeros(NX)
    x[6], x[7] = 0.3, 0.2  # paper frame roll right, pitch nose down
    w_frd, thrust = guard.hover_rates_frd(x)
    assert w_frd[0] < 0 and w_frd[1] > 0  # FRD: roll left, pitch nose up
    assert params.u_hover / params.u_max < thrust < 1.0
