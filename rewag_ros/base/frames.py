"""
Frames and angle conventions.

* Map frame (REP-103): ENU, x east, y north, z up, metres. Yaw is counter-clockwise from east,
  radians, wrapped to [-pi, pi).
* Compass bearing: 0 = north, clockwise, degrees in [0, 360). A magnetic compass reads the
  bearing to magnetic north; ``true = magnetic + declination`` (declination east-positive).
"""

from __future__ import annotations

import numpy as np

TWO_PI = 2.0 * np.pi

PLANAR_VARIANCE = 1e-6  # variance reported for z/roll/pitch (planar motion, known to ~1 mm/mrad)


def wrap_angle(a):
    """Wrap radians to [-pi, pi)."""
    return (np.asarray(a, dtype=float) + np.pi) % TWO_PI - np.pi


def bearing_deg_to_yaw(bearing_deg, declination_rad: float = 0.0):
    """
    Compass bearing (deg, 0 = north, clockwise) -> ENU yaw (rad, 0 = east, CCW).

    ``declination_rad`` (east-positive) converts a magnetic bearing to a true one first.
    """
    true_bearing = np.deg2rad(np.asarray(bearing_deg, dtype=float)) + declination_rad
    return wrap_angle(np.pi / 2.0 - true_bearing)


def yaw_to_bearing_deg(yaw, declination_rad: float = 0.0):
    """ENU yaw (rad) -> compass bearing in degrees [0, 360) (magnetic if declination given)."""
    true_bearing = np.pi / 2.0 - np.asarray(yaw, dtype=float)
    out = np.rad2deg(true_bearing - declination_rad) % 360.0
    # A tiny negative rounding error would otherwise come out as 360.0 instead of 0.
    return np.where(out >= 360.0 - 1e-9, 0.0, out)


def yaw_to_quaternion(yaw):
    """ENU yaw (rad) -> quaternion (x, y, z, w) of a rotation about +z; shape (..., 4)."""
    half = 0.5 * np.asarray(yaw, dtype=float)
    zeros = np.zeros_like(half)
    return np.stack([zeros, zeros, np.sin(half), np.cos(half)], axis=-1)


def quaternion_to_yaw(x, y, z, w):
    """Quaternion (x, y, z, w) -> yaw (rad) about +z (ZYX convention, as tf2 getYaw)."""
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def rotation_2d(yaw):
    """2x2 rotation matrices for yaw (rad); shape (..., 2, 2)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)


def pose_cov_6x6(cov3: np.ndarray) -> np.ndarray:
    """Expand (x, y, yaw) covariance ``(..., 3, 3)`` to ROS 6x6 (x, y, z, roll, pitch, yaw)."""
    cov3 = np.asarray(cov3, dtype=float)
    out = np.zeros(cov3.shape[:-2] + (6, 6))
    idx = np.array([0, 1, 5])
    out[..., idx[:, None], idx[None, :]] = cov3
    for k in (2, 3, 4):
        out[..., k, k] = PLANAR_VARIANCE
    return out
