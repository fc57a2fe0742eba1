"""Motion model: body-frame increments, compass rotation, noise statistics, baseline resets."""

import numpy as np
import pytest

from rewag_ros.base.errors import ConfigError, ShapeError
from rewag_ros.base.frames import rotation_2d
from rewag_ros.localization.motion import (
    MotionModel,
    OdometryAccumulator,
    odometry_increment,
)


def test_odometry_increment_body_frame():
    # Facing north (yaw pi/2) and moving 3 m north = 3 m forward; then 1 m west = 1 m left.
    inc = odometry_increment([5, 5, np.pi / 2], [4, 8, np.pi / 2 + 0.2])
    np.testing.assert_allclose(inc, [3.0, 1.0, 0.2], atol=1e-12)
    with pytest.raises(ShapeError):
        odometry_increment([0, 0], [1, 1, 0])


def test_noise_statistics_match_configuration():
    model = MotionModel(dist_noise_frac=0.02, heading_noise_frac=0.01)
    rng = np.random.default_rng(0)
    n = 200_000
    xy0 = np.zeros((n, 2))
    moved, yaw = model.sample(xy0, np.array([100.0, 0.0]), 100.0, 0.3, rng)
    sigma_psi = 0.01 * 2 * np.pi
    # Along-track: translation noise 2 m (+ a negligible (1 - cos eps) term).
    assert np.std(moved[:, 0]) == pytest.approx(2.0, rel=0.03)
    assert np.mean(moved[:, 0]) == pytest.approx(100 * np.exp(-sigma_psi ** 2 / 2), abs=0.03)
    # Cross-track: heading error swings the 100 m displacement, plus the 2 m noise.
    expected = np.sqrt((100 * np.sqrt((1 - np.exp(-2 * sigma_psi ** 2)) / 2)) ** 2 + 4)
    assert np.std(moved[:, 1]) == pytest.approx(expected, rel=0.03)
    assert np.std(yaw) == pytest.approx(sigma_psi, rel=0.02)
    assert np.mean(yaw) == pytest.approx(0.3, abs=1e-3)


def test_zero_noise_is_exact_and_bad_config_rejected():
    model = MotionModel(0.0, 0.0)
    moved, yaw = model.sample(np.ones((3, 2)), np.array([2.0, -1.0]), 2.2, 1.0,
                              np.random.default_rng(0))
    np.testing.assert_allclose(moved, [[3.0, 0.0]] * 3)
    np.testing.assert_allclose(yaw, 1.0)
    with pytest.raises(ConfigError):
        MotionModel(dist_noise_frac=-0.1, heading_noise_frac=0.0)


def test_accumulator_rotates_odometry_into_map_with_compass():
    # The odom frame is rotated by 0.7 rad and shifted relative to the map: only the compass
    # makes the displacement come out right in the map frame.
    offset = 0.7
    rot = rotation_2d(-offset)
    acc = OdometryAccumulator()
    truth = [(0.0, 0.0, 0.0), (10.0, 0.0, 0.0), (10.0, 0.0, np.pi / 2), (10.0, 10.0, np.pi / 2),
             (10.0, 10.0, np.pi), (0.0, 10.0, np.pi)]
    acc.set_heading(0.0, 0.0)
    for k, (x, y, yaw) in enumerate(truth):
        p = rot @ np.array([x, y]) + (100.0, -50.0)
        acc.add(float(k), p[0], p[1], yaw - offset)
    np.testing.assert_allclose(acc.d_map, [0.0, 10.0], atol=1e-9)
    assert acc.distance_m == pytest.approx(30.0)
    assert acc.angle_rad == pytest.approx(np.pi)
    assert abs(np.cos(acc.heading()) + 1) < 1e-12  # compass + odom turn since: facing west
    acc.clear()
    assert acc.distance_m == 0 and np.all(acc.d_map == 0)


def test_accumulator_heading_and_time_jumps():
    acc = OdometryAccumulator()
    acc.add(0.0, 0, 0, 0)
    acc.add(1.0, 1, 0, 0)
    assert acc.dropped_no_heading == 1 and acc.distance_m == 0
    acc.set_heading(1.0, np.pi / 2)  # robot actually faces north
    acc.add(2.0, 3, 0, 0)
    np.testing.assert_allclose(acc.d_map, [0.0, 2.0], atol=1e-12)
    assert acc.add(0.5, 50, 50, 0) is False  # time went backwards: baseline restarts
    assert acc.time_jumps == 1
    acc.add(0.6, 51, 50, 0)
    np.testing.assert_allclose(acc.d_map, [0.0, 3.0], atol=1e-12)
    with pytest.raises(ShapeError):
        acc.add(0.7, np.nan, 0, 0)
