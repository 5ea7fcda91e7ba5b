"""The Flock of Birds calibration: the sensor-to-bed transform, its configuration and its
inverse."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.errors import ParameterError
from runtime.drivers.bird_calibration import INCH, Calibration
from runtime.drivers.bird_codec import BirdRecord, decode_record, encode_position_angles

CAL = dict(plane_axes=["x", "-z"], rotation=0.3, translation=[0.2, -0.1], phi_angle="roll",
           phi_sign=-1, phi_offset=0.1)


def test_calibration_dict_round_trip_and_defaults():
    c = Calibration.from_dict(CAL)
    assert Calibration.from_dict(c.to_dict()) == c
    assert Calibration.from_dict(None) == Calibration() == Calibration.from_dict({})
    rec = decode_record(encode_position_angles(10.0, -5.0, 3.0, 30.0, 0, 0))
    x, y, phi = Calibration().to_bed(rec)
    assert (x, y) == pytest.approx((rec.x_in * INCH, rec.y_in * INCH))
    assert phi == pytest.approx(math.radians(rec.azimuth_deg))


@pytest.mark.parametrize("bad", [dict(plane_axes=["x", "x"]), dict(plane_axes=["x"]),
                                 dict(plane_axes="xy"), dict(plane_axes=["x", "w"]),
                                 dict(rotation="0"), dict(translation=[0.0]),
                                 dict(translation=5), dict(phi_angle="yaw"), dict(phi_sign=2),
                                 dict(phi_offset=math.nan), dict(scale=1.0), [1, 2]])
def test_calibration_refuses_bad_configuration(bad):
    with pytest.raises(ParameterError):
        Calibration.from_dict(bad)


@settings(max_examples=300, deadline=None)
@given(st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-3.1, 3.1),
       st.sampled_from(["azimuth", "elevation", "roll"]), st.sampled_from([1, -1]),
       st.sampled_from([("x", "y"), ("-y", "z"), ("z", "-x")]))
def test_calibration_inverse(x, y, phi, which, sign, axes):
    c = Calibration(plane_axes=axes, rotation=-0.7, translation=(0.05, 0.1), phi_angle=which,
                    phi_sign=sign, phi_offset=0.2)
    s = c.to_sensor(x, y, phi, out_of_plane_in=4.0)
    rec = BirdRecord(*s, raw=b"")
    x2, y2, phi2 = c.to_bed(rec)
    assert (x2, y2) == pytest.approx((x, y), abs=1e-12)
    assert math.remainder(phi2 - phi, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)

