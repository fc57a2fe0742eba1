"""Magnetometer heading: a rotated (and tilted) Earth field gives the body's true yaw back."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rewag_ros.io.magnetometer import (
    MagneticFieldError,
    field_in_body,
    heading_from_field,
    roll_pitch,
)


def _quat(roll, pitch, yaw):
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def _ang(a, b):
    return abs((a - b + math.pi) % (2 * math.pi) - math.pi)


def test_level_sensor_conventions():
    """Facing magnetic north: yaw pi/2 - D; facing east (no declination): yaw 0."""
    assert heading_from_field([5e-5, 0, -4e-5]) == pytest.approx(math.pi / 2)
    assert heading_from_field([0, 5e-5, -4e-5]) == pytest.approx(0.0)
    assert heading_from_field([5e-5, 0, -4e-5], declination_rad=0.2) == pytest.approx(
        math.pi / 2 - 0.2)


@pytest.mark.parametrize('decl', [0.0, 0.15, -0.3])
def test_rotated_field_gives_the_yaw_back(decl):
    """Over a full turn, the field a level sensor sees at yaw psi gives psi back."""
    for yaw in np.linspace(-math.pi, math.pi, 37)[:-1]:
        m = field_in_body(yaw, decl, inclination_rad=1.1)
        assert _ang(heading_from_field(m, decl), yaw) < 1e-9


def test_tilt_compensation_removes_the_tilt_error():
    """Tilted 15/-10 deg: uncompensated is off by degrees, compensated by ~0."""
    roll, pitch, decl = math.radians(15), math.radians(-10), 0.1
    errs_raw, errs_comp = [], []
    for yaw in np.linspace(-3.0, 3.0, 13):
        m = field_in_body(yaw, decl, inclination_rad=1.15, roll=roll, pitch=pitch)
        errs_raw.append(_ang(heading_from_field(m, decl), yaw))
        errs_comp.append(_ang(heading_from_field(m, decl, _quat(roll, pitch, yaw + 1.0)), yaw))
    assert max(errs_raw) > math.radians(5)
    assert max(errs_comp) < 1e-9


def test_roll_pitch_of_a_quaternion():
    """roll_pitch inverts the ZYX quaternion construction."""
    r, p = roll_pitch(_quat(0.2, -0.3, 1.4))
    assert r == pytest.approx(0.2) and p == pytest.approx(-0.3)


@pytest.mark.parametrize('m,match', [
    ([np.nan, 1e-5, 0], 'finite'), ([1e-5, 1e-5], '3 finite'), ([0, 0, 0], 'outside'),
    ([50.0, 0, 0], 'tesla'), ([1e-7, 0, 5e-5], 'vertical')])
def test_unusable_fields_raise(m, match):
    """NaN, wrong length, zeros, microtesla-as-tesla and vertical fields raise."""
    with pytest.raises(MagneticFieldError, match=match):
        heading_from_field(m)


def test_bad_orientation_raises():
    """A non-unit orientation quaternion for tilt compensation raises."""
    with pytest.raises(MagneticFieldError, match='unit quaternion'):
        heading_from_field([5e-5, 0, -4e-5], 0.0, (0, 0, 0, 0))
