"""
Heading from a magnetometer (``sensor_msgs/MagneticField``), optionally tilt-compensated.

Conventions: the field vector ``m = (m_x, m_y, m_z)`` is measured in ``base_link`` (x forward,
y left, z up), in tesla. The Earth's horizontal field points to magnetic north, its vertical
component down (northern hemisphere). For a level sensor the ENU yaw of the x axis relative to
magnetic north is ``psi_mag = atan2(m_x, m_y)``; with the magnetic declination ``D`` (rad,
positive when magnetic north lies east of true north) the true ENU yaw is ``psi = psi_mag - D``.

Tilt compensation: given the body's orientation (an ``Imu`` quaternion ``(x, y, z, w)``, body ->
ENU), its roll and pitch rotate the field into the horizontal plane first,
``m_level = R_y(pitch) R_x(roll) m``; the yaw in that quaternion is not used.
"""

from __future__ import annotations

import math

import numpy as np

from rewag_ros.base.errors import RewagError

MIN_FIELD_T = 1e-7        # weaker than 0.1 uT: not the Earth's field (sensor off / zeros)
MAX_FIELD_T = 1e-2        # stronger than 10 mT: saturated, or not in tesla
MIN_HORIZONTAL_FRAC = 0.02   # horizontal part below 2 % of |m|: heading undefined


class MagneticFieldError(RewagError, ValueError):
    """A magnetic field vector (or the orientation to level it) cannot give a heading."""


def roll_pitch(q) -> tuple[float, float]:
    """Quaternion ``(x, y, z, w)`` (body -> ENU) -> (roll, pitch) in rad (ZYX convention)."""
    x, y, z, w = (float(v) for v in q)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not math.isfinite(n) or not 0.5 < n < 1.5:
        raise MagneticFieldError(f'orientation quaternion {tuple(q)} is not a unit quaternion')
    x, y, z, w = x / n, y / n, z / n, w / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    return roll, pitch


def level_field(m, roll: float, pitch: float) -> np.ndarray:
    """Rotate a body-frame field ``(3,)`` into the horizontal plane: ``R_y(pitch) R_x(roll) m``."""
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return ry @ rx @ np.asarray(m, dtype=float)


def heading_from_field(m, declination_rad: float = 0.0, orientation=None) -> float:
    """
    Field ``m (3,)`` in base_link (T) -> true ENU yaw of base_link (rad, wrapped to [-pi, pi)).

    ``orientation``: optional quaternion ``(x, y, z, w)`` whose roll/pitch level the field
    (tilt compensation). Raises `MagneticFieldError` on NaN/inf, a field outside
    [`MIN_FIELD_T`, `MAX_FIELD_T`] or one with (almost) no horizontal component.
    """
    m = np.asarray(m, dtype=float).reshape(-1)
    if m.shape != (3,) or not np.all(np.isfinite(m)):
        raise MagneticFieldError(f'magnetic field must be 3 finite values, got {m.tolist()}')
    if not math.isfinite(declination_rad):
        raise MagneticFieldError(f'declination {declination_rad} is not finite')
    norm = float(np.linalg.norm(m))
    if not MIN_FIELD_T <= norm <= MAX_FIELD_T:
        raise MagneticFieldError(f'|field| = {norm:.3g} T is outside [{MIN_FIELD_T:g}, '
                                 f'{MAX_FIELD_T:g}] T (the Earth: ~2.5e-5..6.5e-5 T; is it in '
                                 'tesla?)')
    if orientation is not None:
        m = level_field(m, *roll_pitch(orientation))
    if math.hypot(m[0], m[1]) < MIN_HORIZONTAL_FRAC * norm:
        raise MagneticFieldError('the field is (almost) vertical in the horizontal plane: no '
                                 'heading (sensor tilted without an orientation, or near a pole)')
    psi = math.atan2(m[0], m[1]) - float(declination_rad)
    return (psi + math.pi) % (2.0 * math.pi) - math.pi


def field_in_body(yaw: float, declination_rad: float = 0.0, inclination_rad: float = 1.0,
                  strength_t: float = 5e-5, roll: float = 0.0, pitch: float = 0.0
                  ) -> np.ndarray:
    """
    Return the Earth's field ``(3,)`` (T) a sensor in base_link at (roll, pitch, yaw) measures.

    The inverse of `heading_from_field`, for the simulator and tests; ``inclination_rad`` is
    the dip below the horizon (positive: northern hemisphere, the field points down).
    """
    h, v = strength_t * math.cos(inclination_rad), strength_t * math.sin(inclination_rad)
    world = np.array([h * math.sin(declination_rad), h * math.cos(declination_rad), -v])
    cy, sy = math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    return (rz @ ry @ rx).T @ world
