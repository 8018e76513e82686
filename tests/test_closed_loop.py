"""The paper's scenario in-process (perfect model): accuracy figures of the core issue."""
import numpy as np
import pytest

from offboard.control.closed_loop import fly_paper_helix
from offboard.control.mpc import ControllerConfig
from offboard.control.reference import Helix, flatness_reference
from offboard.model.dynamics import Model
from offboard.model.params import NU


@pytest.fixture(scope="module")
def runs(params):
    cfg = ControllerConfig.load()
    assert cfg.q_diag == (100, 100, 100, 1, 1, 1, 100, 100, 100, 1, 1, 1)  # Table 1, iLQR-MPC row
    assert cfg.r_diag == (1, 1, 1, 1) and cfg.qf_diag == (100,) * 12
    assert cfg.horizon == 40 and cfg.sample_time_s == 0.1 and cfg.iterations == 2
    return {ref: fly_paper_helix(params, cfg.with_(reference=ref), 20.0) for ref in ("flatness", "zero_angle")}


def test_flatness_helix_submillimetre(runs):
    assert runs["flatness"].rmse_pos_m(5.0) <= 1e-3


def test_zero_angle_helix_within_2cm(runs):
    r = runs["zero_angle"].rmse_pos_m(5.0)
    assert r <= 0.02
    assert r > 1e-3  # the zero-angle reference does bias a turning path: flatness removes it


@pytest.mark.parametrize("ref", ["flatness", "zero_angle"])
def test_inputs_within_bounds_and_finite(runs, params, ref):
    run = runs[ref]
    assert np.all(np.isfinite(run.x)) and np.all(np.isfinite(run.u)) and np.all(np.isfinite(run.solve_ms))
    assert np.all(run.u >= params.u_min) and np.all(run.u <= params.u_max)
    # the transient from x0 = 0 (1.41 m off the helix) saturates the rotors: clipping really happens
    assert np.any(run.u_plan > params.u_max) or np.any(run.u_plan < params.u_min)
    assert not np.any(np.isin(run.status, [3, 4]))  # no solver failure


def test_flatness_reference_satisfies_the_model(params):
    """x_d, u_d from flatness satisfy Eq. (1): f(x_d, u_d) = dx_d/dt (central differences)."""
    traj = Helix()
    m = Model(params, 0.1)
    t = np.linspace(0.0, 10.0, 37)
    h = 1e-4
    xd, ud = flatness_reference(traj, t, params)
    xp, _ = flatness_reference(traj, t + h, params)
    xm, _ = flatness_reference(traj, t - h, params)
    dx = (xp - xm) / (2 * h)
    for i in range(len(t)):
        np.testing.assert_allclose(m.deriv(xd[i], ud[i]), dx[i], atol=1e-6)
    assert np.all(ud > params.u_min) and np.all(ud < params.u_max)


def test_paper_eq25_initial_sequence_flies(params):
    """Eq. (25)'s sequence fills the whole first horizon; with 2 iterations per step its far end is
    still being improved when it reaches the front (~4 s), so the transient lasts one horizon longer."""
    run = fly_paper_helix(params, ControllerConfig.load().with_(initial_sequence="paper_eq25"), 12.0)
    e = run.position_error_m()
    assert np.all(np.isfinite(run.x)) and np.all(run.u <= params.u_max) and np.all(run.u >= params.u_min)
    assert e[run.t_s >= 8.0].max() < 1e-4


def test_mpc_runs_faster_than_its_sample_time(params):
    """Control at 50 Hz with T = 0.1 s (re-plan every T, plan + feedback gains between): tracks as
    well as at 10 Hz."""
    from offboard.control.mpc import mpc_from_config

    cfg = ControllerConfig.load()
    mpc = mpc_from_config(params, cfg, Helix(), 12.0)
    plant = Model(params, 0.02)
    x = np.zeros(12)
    errs = []
    for k in range(600):
        t = 0.02 * k
        r = mpc.step(x, t)
        x = plant.step(x, r.u)
        xr, _ = mpc.reference.at(t + 0.02)
        if t >= 5.0:
            errs.append(np.linalg.norm(x[:3] - xr[0, :3]))
    assert np.sqrt(np.mean(np.square(errs))) < 2e-5  # 10 Hz in-process: 4e-6
