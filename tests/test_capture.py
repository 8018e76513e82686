"""Tracking weights (offboard/control/capture.py): the paper's weights acquire the reference, the
stiffer ones track it; the schedule runs on simulated time."""
import hashlib
import math
from dataclasses import replace

import numpy as np
import pytest

from offboard.config import ConfigError, Section
from offboard.control.capture import CaptureSchedule, TrackingConfig
from offboard.control.mpc import ControllerConfig, mpc_from_config
from offboard.control.reference import Helix
from offboard.model.dynamics import Model
from offboard.model.params import NX

ON = TrackingConfig(enabled=True, position_weight_scale=10.0, capture_error_m=0.05, capture_time_s=1.0,
                    release_error_m=0.3, min_rate_hz=40.0)


def test_captures_after_the_error_stayed_small_and_releases_past_the_release_error():
    c = CaptureSchedule(ON)
    tick = 0.02
    for k in range(50):  # 0.98 s below the capture error: not yet
        assert not c.update(k * 0.02, 0.01, tick)
    t = 1.0
    assert c.update(t, 0.01, tick) and c.captures == 1 and c.first_capture_s == 1.0
    # between the capture and the release errors: stays stiff (hysteresis)
    for _ in range(100):
        t += tick
        assert c.update(t, 0.2, tick)
    t += tick
    assert not c.update(t, 0.31, tick) and c.releases == 1
    # a small error again must hold for the whole capture time before the next capture
    t += tick
    assert not c.update(t, 0.01, tick)
    t += 0.5
    assert not c.update(t, 0.06, tick)  # above the capture error: the count starts over
    t += tick
    assert not c.update(t, 0.01, tick)
    t += 0.99
    assert not c.update(t, 0.01, tick)
    t += 0.02
    assert c.update(t, 0.01, tick) and c.captures == 2
    s = c.summary()
    assert s["captures"] == 2 and s["releases"] == 1 and s["first_capture_s"] == 1.0
    assert 0.0 < s["stiff_replan_fraction"] < 1.0


def test_nan_error_or_slow_ticks_release_and_slow_ticks_never_capture():
    c = CaptureSchedule(ON)
    for k in range(200):  # 10 Hz: one tick per re-plan
        assert not c.update(0.1 * k, 0.0, 0.1)
    assert c.captures == 0
    assert not c.update(20.0, 0.0, None)  # tick interval not known yet
    t = 30.0
    for k in range(60):
        c.update(t + 0.02 * k, 0.0, 0.02)
    assert c.stiff
    assert not c.update(t + 2.0, math.nan, 0.02) and c.releases == 1
    for k in range(60):
        c.update(t + 3.0 + 0.02 * k, 0.0, 0.02)
    assert c.stiff
    assert not c.update(t + 5.0, 0.0, 0.05) and c.releases == 2  # the loop slowed to 20 Hz
    c.reset()
    assert not c.stiff


def test_disabled_never_stiffens():
    c = CaptureSchedule(replace(ON, enabled=False))
    assert not any(c.update(0.02 * k, 0.0, 0.02) for k in range(500))
    assert c.summary()["stiff_replan_fraction"] == 0.0


def test_config_release_must_exceed_capture_and_names_the_key():
    with pytest.raises(ConfigError, match="tracking.release_error_m"):
        ControllerConfig.from_section(Section(_controller_yaml(tracking={"capture_error_m": 0.2,
                                                                          "release_error_m": 0.1}), "c.yaml"))
    with pytest.raises(ConfigError, match="tracking.min_rate_hz"):
        ControllerConfig.from_section(Section(_controller_yaml(tracking={"min_rate_hz": -1.0}), "c.yaml"))


def _controller_yaml(**over):
    import yaml
    from offboard.config import default_config_dir
    d = yaml.safe_load((default_config_dir() / "controller.yaml").read_text())
    for k, v in over.items():
        d[k] = {**d.get(k, {}), **v}
    return d


def _helix_50hz(params, cfg, seconds=12.0):
    mpc = mpc_from_config(params, cfg, Helix(), seconds)
    plant = Model(params, 0.02)
    x = np.zeros(NX)
    us = []
    stiff_q = []
    for k in range(int(seconds * 50)):
        r = mpc.step(x, 0.02 * k)
        us.append(r.u)
        stiff_q.append(mpc.solver.q[0])
        x = plant.step(x, r.u)
    return mpc, np.array(us), np.array(stiff_q)


def test_the_mpc_plans_with_the_stiff_weights_once_on_the_reference(params):
    """Paper helix from x0 = 0 (the 1.41 m entry) at 50 Hz: the entry is planned with q_diag as given,
    the tracking with 10x its position and velocity entries, from the first capture on."""
    cfg = ControllerConfig.load()
    assert cfg.tracking.enabled
    mpc, _, q0 = _helix_50hz(params, cfg)
    s = mpc.capture.summary()
    assert s["captures"] == 1 and s["releases"] == 0
    assert 1.0 < s["first_capture_s"] < 6.0
    k = int(round(s["first_capture_s"] / 0.02))
    assert np.all(q0[:k] == cfg.q_diag[0]) and np.all(q0[k:] == 10.0 * cfg.q_diag[0])
    assert np.all(mpc.solver.q[3:6] == 10.0 * np.asarray(cfg.q_diag[3:6]))
    assert np.all(mpc.solver.q[6:] == np.asarray(cfg.q_diag[6:]))


def test_at_10_hz_the_tracking_weights_change_no_bit(params):
    from offboard.control.closed_loop import fly_paper_helix
    cfg = ControllerConfig.load()
    on = fly_paper_helix(params, cfg, 20.0)
    off = fly_paper_helix(params, cfg.with_(tracking=replace(cfg.tracking, enabled=False)), 20.0)
    assert hashlib.sha256(on.u.tobytes()).digest() == hashlib.sha256(off.u.tobytes()).digest()


def test_without_the_estimator_the_tracking_weights_never_engage(params):
    cfg = ControllerConfig.load()
    off = cfg.with_(estimation=cfg.estimation.with_(enabled=False))
    mpc, _, q0 = _helix_50hz(params, off, seconds=8.0)
    assert not mpc.capture.config.enabled and mpc.capture.captures == 0
    assert np.all(q0 == cfg.q_diag[0])
