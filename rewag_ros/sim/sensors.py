"""
Simulated odometry and compass/IMU heading from a ground-truth trajectory, exact noise models.

Ground truth is sampled at times ``t (M,)`` as poses ``(M, 3)`` = (x, y, yaw) in the ENU map
frame plus the arc length ``s (M,)`` driven so far.

Odometry noise model (``odom_noise_frac`` = f, default 0.02; ``odom_rot_noise_frac`` = g,
default 0.02; ``odom_noise_segment_m`` = L, default 10 m)
    The route is cut into consecutive segments of L metres of travel. For segment k three
    errors are drawn once: ``eps_x, eps_y ~ N(0, f^2)`` and ``eps_r ~ N(0, g^2)``. Every
    odometry increment inside the segment, with true body-frame displacement (dx, dy), yaw
    change dpsi and path length ds, is measured as
    ``dx' = dx + eps_x ds``, ``dy' = dy + eps_y ds``, ``dpsi' = dpsi (1 + eps_r)``
    and the increments are integrated from the identity (odom starts at x = y = yaw = 0).
    So the odometry error over any stretch d <= L inside one segment has standard deviation
    exactly f * d along track and f * d across track ("2 % of the distance travelled"),
    independent of the sample rate; over D >> L the errors of the segments add up
    (sigma = f * sqrt(L * D) plus the lever-arm effect of the yaw error). The reported pose
    covariance is the first-order propagation of exactly this model (state x, y, yaw augmented
    with the segment's eps), so it matches the empirical error statistics. Twist = true
    body velocity (v, 0, omega) with the segment's errors: (v (1 + eps_x), v eps_y,
    omega (1 + eps_r)); its covariance is diag((f v)^2, (f v)^2, (g omega)^2).

Heading noise model (``heading_noise_frac`` = h, default 0.01; ``heading_bias_deg`` default 0)
    "1 %" means a standard deviation of 1 % of a full turn: sigma = h * 360 deg = 3.6 deg,
    white (independent per sample), plus an optional constant bias drawn once per drive from
    N(0, heading_bias_deg^2). The IMU orientation and the compass bearing carry the *same*
    noisy heading at each sample (IMU as ENU yaw, compass as bearing 0 = north, clockwise).

Magnetometer (robot-style bags, `simulate_magnetometer`)
    The Earth field of a level robot in base_link, built from the same noisy heading, so it
    agrees with the IMU and compass sample by sample.

GPS (robot-style bags, `simulate_gps_error`)
    Per-axis first-order Gauss-Markov position errors (a few metres, correlated over tens of
    seconds), the way a consumer GNSS receiver wanders.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rewag_ros.base.config import param
from rewag_ros.base.errors import ConfigError, ShapeError, SimError
from rewag_ros.base.frames import rotation_2d, wrap_angle, yaw_to_bearing_deg


@dataclass(frozen=True)
class SensorConfig:
    """Noise levels of the simulated odometry and heading sensors (see module docstring)."""

    odom_noise_frac: float = param(0.02, 'odometry position error per metre travelled (std)',
                                   (0.0, None))
    odom_rot_noise_frac: float = param(0.02, 'odometry relative yaw-rate error (std)', (0.0, None))
    odom_noise_segment_m: float = param(10.0, 'travel over which one odometry error is drawn (m)',
                                        (1e-6, None))
    heading_noise_frac: float = param(0.01, 'heading noise std as a fraction of a full turn',
                                      (0.0, None))
    heading_bias_deg: float = param(0.0, 'std of a constant heading bias drawn per drive (deg)',
                                    (0.0, None))

    def __post_init__(self):
        """Reject negative noise levels and a non-positive segment length."""
        for name in ('odom_noise_frac', 'odom_rot_noise_frac', 'heading_noise_frac',
                     'heading_bias_deg'):
            if getattr(self, name) < 0:
                raise ConfigError(f'sensor {name} must be >= 0, got {getattr(self, name)}')
        if self.odom_noise_segment_m <= 0:
            raise ConfigError('sensor odom_noise_segment_m must be positive, got '
                              f'{self.odom_noise_segment_m}')

    @property
    def heading_sigma_rad(self) -> float:
        """Per-sample heading standard deviation in radians (h * 2 pi)."""
        return self.heading_noise_frac * 2.0 * np.pi


@dataclass(frozen=True)
class Odometry:
    """
    Noisy odometry in the odom frame.

    ``pose (M, 3)`` (x, y, yaw), ``pose_cov (M, 3, 3)``, ``twist (M, 3)`` body (vx, vy, wz),
    ``twist_cov (M, 3, 3)``.
    """

    pose: np.ndarray
    pose_cov: np.ndarray
    twist: np.ndarray
    twist_cov: np.ndarray


@dataclass(frozen=True)
class Heading:
    """Noisy heading: ``yaw (M,)`` ENU rad, ``bearing_deg (M,)`` and its variance (rad^2)."""

    yaw: np.ndarray
    bearing_deg: np.ndarray
    variance_rad2: float


def _check_truth(t, pose, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=float)
    pose = np.asarray(pose, dtype=float)
    s = np.asarray(s, dtype=float)
    if pose.ndim != 2 or pose.shape[1] != 3:
        raise ShapeError(f'ground-truth poses must be (M, 3) = (x, y, yaw), got {pose.shape}')
    if t.shape != (len(pose),) or s.shape != (len(pose),):
        raise ShapeError(f't and s must be (M,) = ({len(pose)},), got {t.shape}, {s.shape}')
    if len(pose) < 1:
        raise SimError('need at least one ground-truth sample')
    if np.any(np.diff(t) < 0) or np.any(np.diff(s) < -1e-9):
        raise SimError('ground-truth times and arc lengths must be non-decreasing')
    return t, pose, s


def simulate_odometry(t, pose, s, cfg: SensorConfig, rng: np.random.Generator) -> Odometry:
    """Noisy odometry for ground truth ``t (M,)``, ``pose (M, 3)``, ``s (M,)`` (see module doc)."""
    t, pose, s = _check_truth(t, pose, s)
    f, g, seg_len = cfg.odom_noise_frac, cfg.odom_rot_noise_frac, cfg.odom_noise_segment_m
    if seg_len <= 0:
        raise SimError(f'odom_noise_segment_m must be positive, got {seg_len}')
    m = len(pose)
    n_seg = int(np.floor(max(s[-1] - s[0], 0.0) / seg_len)) + 1
    eps = rng.standard_normal((n_seg, 3)) * np.array([f, f, g])
    # True body-frame increments.
    dp_world = np.diff(pose[:, :2], axis=0)
    rot_inv = rotation_2d(-pose[:-1, 2])
    dp_body = np.einsum('kij,kj->ki', rot_inv, dp_world)
    dpsi = wrap_angle(np.diff(pose[:, 2]))
    ds = np.diff(s)
    seg_of_step = np.minimum(((0.5 * (s[1:] + s[:-1]) - s[0]) // seg_len).astype(np.int64),
                             n_seg - 1)
    e = eps[seg_of_step]
    dp_meas = dp_body + e[:, :2] * ds[:, None]
    dpsi_meas = dpsi * (1.0 + e[:, 2])
    yaw = np.concatenate([[0.0], np.cumsum(dpsi_meas)])
    step_world = np.einsum('kij,kj->ki', rotation_2d(yaw[:-1]), dp_meas)
    xy = np.concatenate([np.zeros((1, 2)), np.cumsum(step_world, axis=0)])
    odom_pose = np.column_stack([xy, wrap_angle(yaw)])

    # First-order covariance of (x, y, yaw, eps_x, eps_y, eps_r), propagated step by step.
    cov = np.zeros((m, 3, 3))
    p = np.zeros((6, 6))
    p[3:, 3:] = np.diag([f * f, f * f, g * g])
    current = 0
    for k in range(m - 1):
        if seg_of_step[k] != current:  # new segment: fresh, independent errors
            current = seg_of_step[k]
            p[3:, :] = 0.0
            p[:, 3:] = 0.0
            p[3:, 3:] = np.diag([f * f, f * f, g * g])
        c, sn = np.cos(yaw[k]), np.sin(yaw[k])
        jac = np.eye(6)
        jac[0, 2] = -step_world[k, 1]
        jac[1, 2] = step_world[k, 0]
        jac[0, 3], jac[0, 4] = c * ds[k], -sn * ds[k]
        jac[1, 3], jac[1, 4] = sn * ds[k], c * ds[k]
        jac[2, 5] = dpsi[k]
        p = jac @ p @ jac.T
        cov[k + 1] = p[:3, :3]

    # Twist: finite-difference true velocity with the segment's errors applied.
    dt = np.diff(t)
    safe_dt = np.where(dt > 0, dt, np.inf)
    v = np.concatenate([[0.0], ds / safe_dt])
    w = np.concatenate([[0.0], dpsi / safe_dt])
    if m > 1:
        v[0], w[0] = v[1], w[1]
    e_all = eps[np.concatenate([[0], seg_of_step])]
    twist = np.column_stack([v * (1 + e_all[:, 0]), v * e_all[:, 1], w * (1 + e_all[:, 2])])
    twist_cov = np.zeros((m, 3, 3))
    twist_cov[:, 0, 0] = (f * v) ** 2
    twist_cov[:, 1, 1] = (f * v) ** 2
    twist_cov[:, 2, 2] = (g * w) ** 2
    return Odometry(pose=odom_pose, pose_cov=cov, twist=twist, twist_cov=twist_cov)


def simulate_heading(yaw_true, cfg: SensorConfig, rng: np.random.Generator) -> Heading:
    """Noisy compass/IMU heading for true ENU yaw ``(M,)`` (module docstring)."""
    yaw_true = np.asarray(yaw_true, dtype=float)
    if yaw_true.ndim != 1:
        raise ShapeError(f'true yaw must be (M,), got {yaw_true.shape}')
    bias_sigma = np.deg2rad(cfg.heading_bias_deg)
    bias = rng.standard_normal() * bias_sigma
    noise = rng.standard_normal(yaw_true.shape) * cfg.heading_sigma_rad
    yaw = wrap_angle(yaw_true + bias + noise)
    bearing = yaw_to_bearing_deg(yaw)
    return Heading(yaw=yaw, bearing_deg=bearing,
                   variance_rad2=float(cfg.heading_sigma_rad ** 2 + bias_sigma ** 2))


@dataclass(frozen=True)
class MagnetometerConfig:
    """Earth field seen by the robot-style bag's magnetometer (Tesla, base_link axes)."""

    horizontal_t: float = param(2.16e-5, 'horizontal field (T), pointing to magnetic north')
    vertical_t: float = param(-4.29e-5, 'vertical field along base_link z (T; up, < 0: down)')
    declination_rad: float = param(0.05, 'magnetic north this far east of true north (rad)')

    def __post_init__(self):
        """Reject a field without a horizontal component (no heading) and absurd declinations."""
        if not self.horizontal_t > 0:
            raise ConfigError(f'magnetometer horizontal_t must be > 0 T, got {self.horizontal_t}')
        if not abs(self.declination_rad) <= np.pi:
            raise ConfigError('magnetometer declination_rad must be in [-pi, pi], got '
                              f'{self.declination_rad}')


def simulate_magnetometer(yaw_measured, cfg: MagnetometerConfig,
                          heading_sigma_rad: float) -> tuple[np.ndarray, float]:
    """
    Field ``(M, 3)`` (T, base_link x forward, y left, z up) of a level robot, and its variance.

    ``yaw_measured (M,)`` is the noisy ENU heading of `simulate_heading`, so the magnetometer
    carries the same heading error as the IMU and the compass. The horizontal field points to
    magnetic north, ``declination_rad`` east of true north: ``m_x = H sin(yaw + D)``,
    ``m_y = H cos(yaw + D)``, ``m_z = vertical_t``; ``atan2(m_x, m_y) - D`` is the heading.
    The variance per axis (T^2) is that of the heading noise mapped through H.
    """
    yaw = np.asarray(yaw_measured, dtype=float)
    if yaw.ndim != 1:
        raise ShapeError(f'measured yaw must be (M,), got {yaw.shape}')
    psi_mag = yaw + cfg.declination_rad
    field = np.column_stack([cfg.horizontal_t * np.sin(psi_mag),
                             cfg.horizontal_t * np.cos(psi_mag),
                             np.full(yaw.shape, cfg.vertical_t)])
    return field, float((cfg.horizontal_t * heading_sigma_rad) ** 2)


@dataclass(frozen=True)
class GpsConfig:
    """GNSS fixes of the robot-style bag: first-order Gauss-Markov position errors."""

    sigma_m: float = param(1.5, 'std of the east and of the north error (m)')
    vertical_sigma_m: float = param(3.0, 'std of the altitude error (m)')
    correlation_s: float = param(30.0, 'correlation time of the errors (s)')

    def __post_init__(self):
        """Reject negative errors and a non-positive correlation time."""
        if self.sigma_m < 0 or self.vertical_sigma_m < 0:
            raise ConfigError('gps sigma_m and vertical_sigma_m must be >= 0, got '
                              f'{self.sigma_m}, {self.vertical_sigma_m}')
        if not self.correlation_s > 0:
            raise ConfigError(f'gps correlation_s must be > 0, got {self.correlation_s}')


def simulate_gps_error(t, cfg: GpsConfig, rng: np.random.Generator) -> np.ndarray:
    """
    East/north/up position errors ``(M, 3)`` (m) at non-decreasing times ``t (M,)`` (s).

    Each axis is a stationary first-order Gauss-Markov process, exactly discretised for any
    spacing: ``e_k = a e_{k-1} + sqrt(1 - a^2) sigma w_k`` with ``a = exp(-dt / correlation_s)``
    and ``e_0 ~ N(0, sigma^2)``; so every sample has std ``sigma`` and neighbours are correlated
    by ``exp(-dt / correlation_s)``.
    """
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or np.any(np.diff(t) < 0):
        raise SimError('gps times must be a non-decreasing (M,) array')
    sigma = np.array([cfg.sigma_m, cfg.sigma_m, cfg.vertical_sigma_m])
    w = rng.standard_normal((len(t), 3))
    err = np.zeros((len(t), 3))
    if len(t):
        err[0] = w[0] * sigma
    a = np.exp(-np.diff(t) / cfg.correlation_s)
    for k in range(1, len(t)):
        err[k] = a[k - 1] * err[k - 1] + np.sqrt(1.0 - a[k - 1] ** 2) * sigma * w[k]
    return err
