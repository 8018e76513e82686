"""The paper's baselines: standalone iLQR and single-shooting NMPC (offboard.control.baselines)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from offboard.control.baselines import TABLE1_WEIGHTS, NMPCSettings, ShootingNMPC, StandaloneILQR
from offboard.control.ilqr import plan_cost
from offboard.control.reference import Helix, tabulate
from offboard.model.dynamics import Model
from offboard.model.params import NU, NX, VehicleParams

EPS = np.finfo(float).eps


@pytest.fixture(scope="module")
def params():
    return VehicleParams.load()


@pytest.fixture(scope="module")
def refs(params):
    return {k: tabulate(Helix(), params, k, 14.0, dt_s=0.005) for k in ("zero_angle", "flatness")}


def _nmpc_window(params, ref, N=40, t_s=2.0, seed=0, tilted=False):
    rng = np.random.default_rng(seed)
    c = ShootingNMPC(params, ref, horizon=N)
    ref.fill(t_s, c.T, c.xr, c.ur)
    x0 = np.zeros(NX)
    x0[0:3] = rng.normal(0.0, 0.5, 3)
    x0[3:6] = rng.normal(0.0, 0.5, 3)
    if tilted:
        x0[6:9] = rng.uniform(-0.7, 0.7, 3)   # up to 40 deg
        x0[9:12] = rng.normal(0.0, 1.0, 3)
    us = params.u_hover + rng.normal(0.0, 0.8, (N, NU))
    return c, x0, us


@pytest.mark.parametrize("tilted", [False, True])
@pytest.mark.parametrize("seed", [1, 2])
def test_nmpc_adjoint_gradient_matches_central_differences(params, refs, seed, tilted):
    c, x0, us = _nmpc_window(params, refs["zero_angle"], seed=seed, tilted=tilted)
    J, g = c.cost_grad(x0, us.ravel())
    U = us.ravel()
    # central differences: truncation ~ h^2 |J'''| / 6, rounding ~ eps |J| / h. With h = eps^(1/3) s
    # (s = input scale) both are ~ eps^(2/3) |J|; allow a factor 100 above that.
    s = max(1.0, float(np.abs(U).max()))
    h = EPS ** (1.0 / 3.0) * s
    tol = 100.0 * EPS ** (2.0 / 3.0) * max(1.0, abs(J)) * s
    rng = np.random.default_rng(100 + seed)
    idx = np.concatenate([[0, 1, 2, 3, len(U) - 1], rng.choice(len(U), 40, replace=False)])
    for i in idx:
        e = np.zeros_like(U)
        e[i] = h
        fd = (c.cost_grad(x0, U + e)[0] - c.cost_grad(x0, U - e)[0]) / (2 * h)
        assert abs(fd - g[i]) <= tol, (i, fd, g[i], tol)
    # a random direction exercises every component at once
    d = rng.normal(size=U.shape)
    d /= np.linalg.norm(d)
    fd = (c.cost_grad(x0, U + h * d)[0] - c.cost_grad(x0, U - h * d)[0]) / (2 * h)
    assert abs(fd - g @ d) <= tol
    # and the gradient is not trivially small (the check would pass for g = 0 otherwise)
    assert np.linalg.norm(g) > 1e3 * tol


def test_nmpc_cost_equals_ilqr_plan_cost_with_unit_tau(params, refs):
    """Oracle from a different code path: ilqr.plan_cost with tau = 1 and no AL terms."""
    c, x0, us = _nmpc_window(params, refs["flatness"], seed=5, tilted=True)
    J, _ = c.cost_grad(x0, us.ravel())
    N = us.shape[0]
    lam = np.zeros((N, 2 * NU))
    mu = np.zeros((N, 2 * NU))
    Jref = plan_cost(c.xs, us, c.xr, c.ur, c.q, c.r, c.qf, np.ones(N), np.full(NU, -1e9),
                     np.full(NU, 1e9), lam, mu)
    assert J == pytest.approx(Jref, rel=1e-12)
    # c.xs holds the rollout, checked against the plain model
    m = Model(params, c.T)
    x = x0.copy()
    for k in range(N):
        x = m.step(x, us[k])
    np.testing.assert_allclose(c.xs[N], x, rtol=0, atol=1e-12)


def test_nmpc_gradient_runs_with_jit_disabled(params, refs, tmp_path):
    """The same kernel as plain Python (NUMBA_DISABLE_JIT=1) gives the compiled result."""
    c, x0, us = _nmpc_window(params, refs["zero_angle"], N=8, seed=3, tilted=True)
    J, g = c.cost_grad(x0, us.ravel())
    np.savez(tmp_path / "case.npz", x0=x0, us=us, xr=c.xr, ur=c.ur)
    code = (
        "import json, numpy as np\n"
        "from offboard.control.baselines import ShootingNMPC\n"
        "from offboard.control.reference import Helix, tabulate\n"
        "from offboard.model.params import VehicleParams\n"
        "import numba\n"
        "assert numba.config.DISABLE_JIT\n"
        "p = VehicleParams.load()\n"
        f"d = np.load(r'{tmp_path / 'case.npz'}')\n"
        "c = ShootingNMPC(p, tabulate(Helix(), p, 'zero_angle', 2.0), horizon=8)\n"
        "c.xr[:] = d['xr']; c.ur[:] = d['ur']\n"
        "J, g = c.cost_grad(d['x0'], d['us'].ravel())\n"
        "print(json.dumps({'J': J, 'g': g.tolist()}))\n")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout)
    assert res["J"] == pytest.approx(J, rel=1e-12)
    np.testing.assert_allclose(res["g"], g, rtol=1e-10, atol=1e-10)


def test_nmpc_hard_bounds_hold_when_the_optimum_lies_outside(params):
    """A reference far above asks for full thrust: SLSQP must saturate at u_max, not exceed it."""
    from offboard.control.reference import TabulatedReference
    xd = np.zeros((3, NX))
    xd[:, 2] = 50.0
    ref = TabulatedReference(0.0, 10.0, xd, np.full((3, NU), params.u_hover))
    c = ShootingNMPC(params, ref, horizon=20, settings=NMPCSettings(maxiter=50))
    st = c.step(np.zeros(NX), 0.0)
    sol = c.us
    assert np.all(sol <= params.u_max + 1e-9) and np.all(sol >= params.u_min - 1e-9)
    assert np.all(st.u == st.u_command)  # applied as returned, no clipping
    assert st.u.min() > params.u_max - 1e-3  # saturated: the bound is active
    assert st.plan_violation <= 1e-9


def _fly(controller, ref, params, duration_s):
    m = Model(params, controller.T)
    K = int(round(duration_s / controller.T))
    t = controller.T * np.arange(K + 1)
    x = np.zeros((K + 1, NX))
    u = np.zeros((K, NU))
    steps = []
    for k in range(K):
        s = controller.step(x[k], t[k])
        steps.append(s)
        u[k] = s.u
        x[k + 1] = m.step(x[k], s.u)
    xr = ref.at(t)[0]
    err = np.linalg.norm(x[:, :3] - xr[:, :3], axis=1)
    return t, x, u, err, steps


# zero-angle reference (the paper's): angles held at 0 bias a turning path by O(1-15 cm)
# flatness reference: dynamically consistent, a correct controller tracks to well under 2 cm
BOUND_M = {"zero_angle": 0.3, "flatness": 0.02}


@pytest.mark.parametrize("kind", ["zero_angle", "flatness"])
def test_standalone_ilqr_tracks_helix_within_bounds(params, refs, kind):
    ref = refs[kind]
    c = StandaloneILQR(params, ref)
    t, x, u, err, steps = _fly(c, ref, params, 8.0)
    assert c.plans == 2  # 80 periods, re-planned after the 40 planned inputs were used
    assert [s.optimized for s in steps].count(True) == 2 and steps[0].optimized and steps[40].optimized
    assert np.all(np.isfinite(x))
    assert err[0] > 1.0  # starts 1.41 m off the helix
    assert err[t >= 5.0].max() < BOUND_M[kind]
    assert np.all(u >= params.u_min) and np.all(u <= params.u_max)


def test_standalone_ilqr_executes_its_plan_with_feedback(params, refs):
    """On the perfect model the flown states are the plan's; a state offset moves u by K dx."""
    ref = refs["flatness"]
    c = StandaloneILQR(params, ref)
    x = np.zeros(NX)
    s0 = c.step(x, 0.0)
    xs_plan = c._xs.copy()
    m = Model(params, c.T)
    x = m.step(x, s0.u)
    np.testing.assert_allclose(x, xs_plan[1], atol=1e-9)
    dx = np.zeros(NX)
    dx[2] = 0.05  # 5 cm high
    s1 = c.step(x + dx, 0.1)
    assert not s1.optimized
    np.testing.assert_allclose(s1.u_command, c._us[1] + c._K[1] @ dx, atol=1e-12)
    assert abs(s1.u_command - c._us[1]).max() > 1e-3  # the gains do act


@pytest.mark.parametrize("kind", ["zero_angle", "flatness"])
def test_nmpc_tracks_helix_within_bounds(params, refs, kind):
    ref = refs[kind]
    c = ShootingNMPC(params, ref)
    t, x, u, err, steps = _fly(c, ref, params, 7.0)
    assert np.all(np.isfinite(x))
    assert err[t >= 5.0].max() < BOUND_M[kind]
    assert np.all(u >= params.u_min - 1e-9) and np.all(u <= params.u_max + 1e-9)
    assert max(s.plan_violation for s in steps) <= 1e-9
    # warm start: later steps need far fewer SQP iterations than the cold first one
    its = np.array([s.iterations for s in steps])
    assert np.median(its[10:]) < its[0]


def test_table1_weights_are_distinct_rows():
    w = TABLE1_WEIGHTS
    assert w["ilqr"].q_diag[0] == 10 and w["nmpc"].r_diag[0] == 0.01 and w["ilqr_mpc"].qf_diag[0] == 100
    assert len({w[k] for k in w}) == 3


def test_bad_settings_are_loud(params, refs):
    with pytest.raises(ValueError, match="maxiter"):
        NMPCSettings(maxiter=0)
    with pytest.raises(ValueError, match="ftol"):
        NMPCSettings(ftol=-1.0)
    with pytest.raises(ValueError, match="iterations"):
        StandaloneILQR(params, refs["flatness"], iterations=0)
    c = ShootingNMPC(params, refs["flatness"], horizon=5)
    with pytest.raises(ValueError, match="finite"):
        c.step(np.full(NX, np.nan), 0.0)
