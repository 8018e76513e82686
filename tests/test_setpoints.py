"""Setpoint encoders: type masks pinned, exact actuator mapping, refusal of NaN / out-of-range."""
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from offboard.link import setpoints as sp  # noqa: E402
from offboard.model import frames  # noqa: E402
from offboard.model.mixer import u_from_normalized  # noqa: E402


def test_type_masks_are_the_mavlink_values():
    assert sp.TYPE_MASK_RATES_THRUST == 128 == mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    assert sp.TYPE_MASK_ATTITUDE_THRUST == 7
    assert sp.AttitudeTargetMask.BODY_PITCH_RATE_IGNORE == mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    assert sp.AttitudeTargetMask.THROTTLE_IGNORE == mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE


def roundtrip(msg):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    buf = msg.pack(mav)
    return mavlink.MAVLink(None).decode(bytearray(buf))


def test_actuator_wire_roundtrip_recovers_u_exactly(params, rng):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    for _ in range(20):
        u = rng.uniform(params.u_min, params.u_max, 4)
        a = sp.actuator_from_u(u, params)
        m = roundtrip(sp.encode_actuator(mav, a, 123, 1, 1))
        assert m.group_mlx == 0 and (m.target_system, m.target_component) == (1, 1)
        c = np.array(m.controls[:4], dtype=float)
        rpy_paper = frames.body_frd_to_paper(c[:3])
        u2 = u_from_normalized([*rpy_paper, c[3]], params)
        # float32 on the wire: |u| <= 7 gives ~1e-6 resolution
        np.testing.assert_allclose(u2, u, atol=5e-6)


def test_rate_thrust_encoding(params):
    mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=191)
    x = np.zeros(12)
    x[9:12] = [0.1, 0.2, 0.3]  # paper (FLU) Euler rates at level attitude = body rates
    s = sp.rate_thrust_from_plan(x, np.full(4, params.u_hover), params)
    assert s.body_rate_frd_rad_s == pytest.approx((0.1, -0.2, -0.3))
    assert s.thrust_norm == pytest.approx(params.u_hover / params.u_max)
    m = roundtrip(sp.encode_rate_thrust(mav, s, 1000, 1, 1))
    assert m.type_mask == 128 and list(m.q) == [0.0, 0.0, 0.0, 0.0]
    assert m.body_pitch_rate == pytest.approx(-0.2) and m.thrust == pytest.approx(s.thrust_norm)


@pytest.mark.parametrize("bad", [
    sp.RateThrustSetpoint((float("nan"), 0.0, 0.0), 0.5),
    sp.RateThrustSetpoint((0.0, 0.0, 0.0), float("inf")),
    sp.RateThrustSetpoint((0.0, 0.0, 0.0), 1.2),
    sp.RateThrustSetpoint((0.0, 50.0, 0.0), 0.5),
])
def test_bad_rate_setpoints_are_refused(bad):
    mav = mavlink.MAVLink(None)
    with pytest.raises(sp.SetpointError):
        sp.encode_rate_thrust(mav, bad, 0, 1, 1)


@pytest.mark.parametrize("bad", [(float("nan"), 0, 0, 0.5), (0, 0, 1.5, 0.5), (0, 0, 0, -0.1)])
def test_bad_actuator_setpoints_are_refused(bad):
    with pytest.raises(sp.SetpointError):
        sp.encode_actuator(mavlink.MAVLink(None), sp.ActuatorSetpoint(bad), 0, 1, 1)
