"""
Odometry motion model: odom-frame increments rotated into the map frame with the compass.

Wheel/visual odometry gives poses ``(x, y, yaw)`` in a drifting ``odom`` frame; only its
*increments* are trusted. Each increment is expressed in the robot's body frame (the frame of the
earlier pose) and rotated into the ENU map frame with the **compass heading** (absolute, no drift)
propagated between compass readings by the odometry's own yaw change::

    d_body = R(-yaw_odom_prev) @ (p_odom_cur - p_odom_prev)
    psi_map(t) = psi_compass(t_c) + (yaw_odom(t) - yaw_odom(t_c))      # t_c: last compass time
    D_map += R(psi_map at the increment's midpoint) @ d_body

`OdometryAccumulator` sums ``D_map``, the distance travelled and the absolute turn since the last
filter update. `MotionModel.sample` moves particles by the accumulated displacement with noise:

* heading noise: each particle draws ``eps_i ~ N(0, sigma_psi^2)`` with
  ``sigma_psi = heading_noise_frac * 2 pi`` (default 1 % of a full turn = 3.6 deg); its
  displacement is ``R(eps_i) @ D_map`` and its heading ``psi_map + eps_i``;
* distance noise: ``N(0, (dist_noise_frac * distance)^2)`` added independently to east and north
  (default 2 % of the distance travelled since the last update).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rewag_ros.base.errors import ConfigError, ShapeError
from rewag_ros.base.frames import TWO_PI, rotation_2d, wrap_angle
from rewag_ros.localization.cloud_kernel import move


def odometry_increment(prev, cur) -> np.ndarray:
    """
    Odom poses ``prev (3,)``, ``cur (3,)`` as (x, y, yaw) -> body-frame (dx, dy, dyaw) ``(3,)``.

    ``(dx, dy)`` is the translation expressed in the frame of ``prev`` (dx forward, dy left);
    ``dyaw`` is wrapped to [-pi, pi).
    """
    prev = np.asarray(prev, dtype=float)
    cur = np.asarray(cur, dtype=float)
    if prev.shape != (3,) or cur.shape != (3,):
        raise ShapeError(f'odometry poses must have shape (3,), got {prev.shape}, {cur.shape}')
    d = rotation_2d(-prev[2]) @ (cur[:2] - prev[:2])
    return np.array([d[0], d[1], float(wrap_angle(cur[2] - prev[2]))])


@dataclass(frozen=True)
class MotionModel:
    """Noise levels of the prediction step (see the module docstring for the exact model)."""

    dist_noise_frac: float       # defaults: LocalizerConfig.dist_noise_frac / heading_noise_frac
    heading_noise_frac: float

    def __post_init__(self):
        if self.dist_noise_frac < 0 or self.heading_noise_frac < 0:
            raise ConfigError('motion noise fractions must be >= 0, got '
                              f'{self.dist_noise_frac}, {self.heading_noise_frac}')

    @property
    def heading_sigma_rad(self) -> float:
        """Return the standard deviation of the per-particle heading error in radians."""
        return self.heading_noise_frac * TWO_PI

    def sample(self, xy: np.ndarray, d_map, distance_m: float, heading_yaw: float,
               rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """
        Move ``xy (N, 2)`` by ``d_map (2,)``; return new positions ``(N, 2)``, headings ``(N,)``.

        ``distance_m`` (path length behind ``d_map``) scales the translation noise;
        ``heading_yaw`` is the nominal map-frame heading the particles' headings scatter around.
        """
        xy = np.asarray(xy, dtype=np.float64)
        d_map = np.asarray(d_map, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ShapeError(f'particle positions must have shape (N, 2), got {xy.shape}')
        if d_map.shape != (2,):
            raise ShapeError(f'displacement must have shape (2,), got {d_map.shape}')
        n = xy.shape[0]
        # float32 draws (half the cost of float64); positions stay float64.
        eps = rng.standard_normal(n, dtype=np.float32)
        eps *= np.float32(self.heading_sigma_rad)
        c, s = np.cos(eps), np.sin(eps)       # numpy's float32 trig is SIMD, numba's is not
        sigma_d = self.dist_noise_frac * abs(float(distance_m))
        noise = np.zeros((0, 2), np.float32)
        if sigma_d > 0:
            noise = rng.standard_normal((n, 2), dtype=np.float32)
            noise *= np.float32(sigma_d)
        return move(np.ascontiguousarray(xy), c, s, d_map, noise, float(heading_yaw), eps)


class OdometryAccumulator:
    """
    Sums odometry increments in the map frame between filter updates (no randomness).

    `add` takes odom-frame poses in time order; a pose older than the previous one (a looping
    bag, a reset odometry source) restarts the baseline and is reported by the return value.
    Until a compass heading has been given with `set_heading`, increments cannot be rotated
    into the map frame and are dropped (counted in ``dropped_no_heading``).
    """

    def __init__(self):
        self.reset_baseline()
        self._heading: float | None = None
        self._odom_yaw_at_heading: float | None = None
        self.dropped_no_heading = 0
        self.time_jumps = 0
        self.clear()

    def reset_baseline(self) -> None:
        """Forget the previous odometry pose: the next `add` only sets the baseline."""
        self._last: np.ndarray | None = None
        self._last_t: float | None = None

    def clear(self) -> None:
        """Zero the motion accumulated since the last update."""
        self.d_map = np.zeros(2)
        self.distance_m = 0.0
        self.angle_rad = 0.0

    @property
    def has_heading(self) -> bool:
        """Whether a compass heading has been received."""
        return self._heading is not None

    def set_heading(self, t: float, yaw_map: float) -> None:
        """Record the absolute map-frame heading (ENU yaw, rad) measured at time ``t``."""
        del t
        yaw_map = float(yaw_map)
        if not np.isfinite(yaw_map):
            raise ShapeError(f'heading must be finite, got {yaw_map}')
        self._heading = float(wrap_angle(yaw_map))
        self._odom_yaw_at_heading = None if self._last is None else float(self._last[2])

    def heading(self) -> float | None:
        """Return the map-frame heading: last compass heading + odometry turn since then."""
        if self._heading is None:
            return None
        if self._odom_yaw_at_heading is None or self._last is None:
            return self._heading
        return float(wrap_angle(self._heading + self._last[2] - self._odom_yaw_at_heading))

    def add(self, t: float, x: float, y: float, yaw: float) -> bool:
        """Add an odom-frame pose at time ``t``; return False if it restarted the baseline."""
        pose = np.array([x, y, yaw], dtype=float)
        if not np.all(np.isfinite(pose)) or not np.isfinite(t):
            raise ShapeError(f'odometry pose/time must be finite, got t={t}, pose={pose}')
        if self._last_t is not None and t < self._last_t:
            self.time_jumps += 1
            self.reset_baseline()
            self._last, self._last_t = pose, float(t)
            self._odom_yaw_at_heading = None
            return False
        if self._last is None:
            self._last, self._last_t = pose, float(t)
            if self._heading is not None and self._odom_yaw_at_heading is None:
                self._odom_yaw_at_heading = float(yaw)
            return True
        inc = odometry_increment(self._last, pose)
        psi_prev = self.heading()
        self._last, self._last_t = pose, float(t)
        if psi_prev is None:
            self.dropped_no_heading += 1
            return True
        if self._odom_yaw_at_heading is None:
            self._odom_yaw_at_heading = float(yaw) - inc[2]
        psi_mid = psi_prev + 0.5 * inc[2]
        self.d_map += rotation_2d(psi_mid) @ inc[:2]
        self.distance_m += float(np.hypot(inc[0], inc[1]))
        self.angle_rad += abs(float(inc[2]))
        return True
