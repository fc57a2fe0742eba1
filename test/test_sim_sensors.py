"""Noise statistics of the simulated odometry and heading match their configuration."""

import numpy as np
import pytest
from sim_drive_helpers import grid_network

from rewag_ros.base.errors import ShapeError
from rewag_ros.base.frames import bearing_deg_to_yaw, rotation_2d, wrap_angle
from rewag_ros.sim.route import RouteConfig, plan_route
from rewag_ros.sim.sensors import SensorConfig, simulate_heading, simulate_odometry


def _straight(length_m: float, step_m: float, yaw: float = 0.7):
    s = np.arange(0.0, length_m + 1e-9, step_m)
    xy = np.column_stack([np.cos(yaw) * s, np.sin(yaw) * s]) + np.array([100.0, -50.0])
    pose = np.column_stack([xy, np.full(len(s), yaw)])
    return s / 8.0, pose, s  # 8 m/s


def test_heading_noise_is_one_percent_of_a_turn():
    rng = np.random.default_rng(0)
    truth = rng.uniform(-np.pi, np.pi, 40000)
    cfg = SensorConfig()
    h = simulate_heading(truth, cfg, np.random.default_rng(1))
    err = wrap_angle(h.yaw - truth)
    sigma = 0.01 * 2 * np.pi
    assert abs(err.std() / sigma - 1.0) < 0.03
    assert abs(err.mean()) < 4 * sigma / np.sqrt(len(err))
    assert h.variance_rad2 == pytest.approx(sigma ** 2)
    # The compass bearing carries exactly the same noisy heading (0 = north, clockwise).
    assert np.allclose(wrap_angle(bearing_deg_to_yaw(h.bearing_deg) - h.yaw), 0.0, atol=1e-9)
    assert np.all((h.bearing_deg >= 0) & (h.bearing_deg < 360))
    # Scaling the configuration scales the noise.
    h5 = simulate_heading(truth, SensorConfig(heading_noise_frac=0.02), np.random.default_rng(1))
    assert wrap_angle(h5.yaw - truth).std() / err.std() == pytest.approx(2.0, rel=0.02)


def test_heading_bias_is_constant_per_drive():
    truth = np.zeros(5000)
    cfg = SensorConfig(heading_noise_frac=0.0, heading_bias_deg=2.0)
    biases = [simulate_heading(truth, cfg, np.random.default_rng(k)).yaw for k in range(400)]
    assert all(np.ptp(b) < 1e-12 for b in biases)
    assert np.std([b[0] for b in biases]) == pytest.approx(np.deg2rad(2.0), rel=0.12)


def test_odometry_starts_at_identity_and_error_is_two_percent_per_segment():
    t, pose, s = _straight(200.0, 0.8)
    seg = SensorConfig().odom_noise_segment_m
    along, across = [], []
    for seed in range(40):
        odo = simulate_odometry(t, pose, s, SensorConfig(), np.random.default_rng(seed))
        assert np.allclose(odo.pose[0], 0.0) and np.allclose(odo.pose_cov[0], 0.0)
        # Straight line: odometry x should be s, y should be 0; error increments per segment.
        at = np.interp(np.arange(0, 201, seg), s, odo.pose[:, 0])
        ac = np.interp(np.arange(0, 201, seg), s, odo.pose[:, 1])
        along.extend(np.diff(at) / seg - 1.0)
        across.extend(np.diff(ac) / seg)
    assert abs(np.std(along) / 0.02 - 1.0) < 0.08
    assert abs(np.std(across) / 0.02 - 1.0) < 0.08
    assert abs(np.corrcoef(along, across)[0, 1]) < 0.1


def test_odometry_noise_does_not_depend_on_the_sample_rate():
    a = simulate_odometry(*_straight(100.0, 0.5), SensorConfig(), np.random.default_rng(7))
    b = simulate_odometry(*_straight(100.0, 2.0), SensorConfig(), np.random.default_rng(7))
    assert np.allclose(a.pose[-1], b.pose[-1], atol=1e-9)
    assert np.allclose(a.pose_cov[-1], b.pose_cov[-1], rtol=1e-6, atol=1e-12)
    # Reported covariance on a straight line: f^2 * L * D per axis (independent segments).
    assert a.pose_cov[-1][0, 0] == pytest.approx(0.02 ** 2 * 10.0 * 100.0, rel=1e-6)


def test_reported_covariance_matches_empirical_error_on_a_curvy_route():
    route = plan_route(grid_network(), 300.0, RouteConfig(), np.random.default_rng(5))
    s = np.arange(0.0, route.length_m + 1e-9, 1.0)
    xy, yaw = route.at(s)
    pose = np.column_stack([xy, yaw])
    t = s / 8.0
    # Truth expressed in the odom frame (identity at the start).
    rel = np.einsum('ij,kj->ki', rotation_2d(-yaw[0]), xy - xy[0])
    errors, covs = [], []
    for seed in range(300):
        odo = simulate_odometry(t, pose, s, SensorConfig(), np.random.default_rng(seed))
        errors.append(np.r_[odo.pose[-1, :2] - rel[-1],
                            wrap_angle(odo.pose[-1, 2] - wrap_angle(yaw[-1] - yaw[0]))])
        covs.append(odo.pose_cov[-1])
    errors = np.asarray(errors)
    emp = np.cov(errors.T)
    rep = np.mean(covs, axis=0)
    for k in range(3):
        assert 0.8 < emp[k, k] / rep[k, k] < 1.25, (k, emp[k, k], rep[k, k])
    assert np.all(np.linalg.eigvalsh(rep) > 0)


def test_twist_is_true_velocity_with_segment_errors():
    t, pose, s = _straight(100.0, 0.8)
    odo = simulate_odometry(t, pose, s, SensorConfig(), np.random.default_rng(2))
    assert np.allclose(odo.twist[:, 0], 8.0, rtol=0.1)
    assert np.allclose(odo.twist_cov[:, 0, 0], (0.02 * 8.0) ** 2)
    zero = simulate_odometry(t, pose, s, SensorConfig(odom_noise_frac=0.0),
                             np.random.default_rng(2))
    assert np.allclose(zero.twist[:, :2], [8.0, 0.0])
    assert np.allclose(zero.pose[:, 0], s) and np.allclose(zero.pose[:, 1], 0.0)


def test_shapes_are_checked():
    with pytest.raises(ShapeError):
        simulate_odometry(np.zeros(3), np.zeros((3, 2)), np.zeros(3), SensorConfig(),
                          np.random.default_rng(0))
    with pytest.raises(ShapeError):
        simulate_heading(np.zeros((3, 2)), SensorConfig(), np.random.default_rng(0))
