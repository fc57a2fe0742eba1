"""
Mode check: the few heaviest places of the particle cloud re-scored by the field's teacher.

The field map scores every particle in a few gathers, but its student network reproduces its
teacher (the view-warp matcher, `rewag_ros.model.view_warp`) only partly; the teacher is far
better on real photographs (doc/model.md) and costs a CNN pass per pose, too much for
30,000 particles but not for a handful. So, per update, after the field map's scores:

1. the particles are binned into cells of ``cell_m`` (the tile size) and the ``modes``
   heaviest cells under the posterior (prior weights + this frame's field scores) are taken;
   if one cell holds all but ``1 - single_mode_mass`` of the weight the cloud has one mode and
   nothing is re-scored (the usual case once localized: no cost);
2. each taken cell's weighted mean position and circular mean heading is a pose: the map's
   imagery is warped into the camera's view there (`FieldMap.view_at`) and the teacher
   compares it with the camera crop (one batched CNN pass: the crop + one warp per cell);
3. the teacher's cosine ``s`` goes through a Gaussian measurement model of its own ``sigma``;
   the particles of a re-scored cell get that log-likelihood, every other particle the lowest
   of them (no better than the worst place that was checked), and it is added to the field
   map's.
"""

from __future__ import annotations

import numpy as np

from rewag_ros.base.errors import ConfigError, ShapeError
from rewag_ros.localization.measurement import GaussianMeasurementModel


class ModeCheck:
    """Re-score the heaviest cells of a particle cloud with the teacher (module docstring)."""

    def __init__(self, ground, field_map, modes: int, sigma: float, cell_m: float,
                 single_mode_mass: float = 0.99):
        if field_map.aerial is None:
            raise ConfigError('mode_check_modes > 0 re-scores poses on the field map\'s '
                              'imagery, and this field map holds none (built by an older '
                              'version): rebuild it with `rewag db field`, or set '
                              'mode_check_modes: 0')
        if modes < 2 or not cell_m > 0 or not 0.0 < single_mode_mass <= 1.0:
            raise ConfigError(f'mode check: need modes >= 2 (got {modes}), cell_m > 0 (got '
                              f'{cell_m}) and single_mode_mass in (0, 1] (got '
                              f'{single_mode_mass})')
        self.ground, self.field_map = ground, field_map
        self.modes, self.cell_m, self.single_mode_mass = int(modes), float(cell_m), \
            float(single_mode_mass)
        self.sigma = float(sigma)
        self.measurement = GaussianMeasurementModel(self.sigma, 0.0)
        self.last_poses = np.zeros((0, 3))                # (M, 3) x, y, yaw of the last check
        self.last_scores = np.zeros(0)                    # (M,) their teacher cosines

    @property
    def places(self) -> int:
        """How many places the last update re-scored (0: one mode, nothing checked)."""
        return int(self.last_scores.size)

    def cells(self, xy: np.ndarray, log_w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Cell of every particle ``(N,)`` and the heaviest cells, heaviest first ``(M,)``.

        ``xy: (N, 2)`` map positions, ``log_w: (N,)`` log-weights (need not be normalised).
        ``M`` is 0 when one cell holds ``single_mode_mass`` of the weight (or none is finite).
        """
        return self._cells(xy, log_w)[:2]

    def _cells(self, xy: np.ndarray, log_w: np.ndarray):
        """`cells`, and the weights ``(N,)`` relative to the heaviest particle (or None)."""
        xy = np.asarray(xy, dtype=np.float64)
        log_w = np.asarray(log_w, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2 or log_w.shape != xy.shape[:1]:
            raise ShapeError(f'mode check: expected xy (N, 2) and log_w (N,), got {xy.shape} '
                             f'and {log_w.shape}')
        if not len(xy):
            return np.zeros(0, np.int64), np.zeros(0, np.int64), None
        # one column at a time: axis-0 reductions of the (N, 2) array took 2.5 times as long
        # (this runs in every update)
        i = np.floor(xy[:, 0] * (1.0 / self.cell_m)).astype(np.int64)
        j = np.floor(xy[:, 1] * (1.0 / self.cell_m)).astype(np.int64)
        i -= i.min()
        j -= j.min()
        rows = int(j.max()) + 1
        cell = i * rows + j
        if (int(i.max()) + 1) * rows > 4 * len(cell) + 4096:   # far-flung: compact the ids
            _, cell = np.unique(cell, return_inverse=True)
        top = np.max(log_w)
        if not np.isfinite(top):
            return cell, np.zeros(0, np.int64), None
        w = np.exp(log_w - top)
        mass = np.bincount(cell, w)
        mass /= mass.sum()
        order = np.argsort(-mass, kind='stable')
        if mass[order[0]] >= self.single_mode_mass:
            return cell, np.zeros(0, np.int64), w
        order = order[:self.modes]
        return cell, order[mass[order] > 0], w

    def log_likelihood(self, view: np.ndarray, xy: np.ndarray, yaw: np.ndarray,
                       log_w: np.ndarray) -> np.ndarray | float:
        """
        Return the teacher's log-likelihood ``(N,)`` of every particle (0.0: one mode).

        ``view: (H, W, 3)`` uint8 camera crop (the field's view), ``xy: (N, 2)``, ENU
        ``yaw: (N,)``, ``log_w: (N,)`` the posterior log-weights the modes are read from.
        """
        yaw = np.asarray(yaw, dtype=np.float64)
        if yaw.shape != np.shape(log_w):
            raise ShapeError(f'mode check: yaw must be (N,) = {np.shape(log_w)}, got '
                             f'{yaw.shape}')
        cell, top, w = self._cells(xy, log_w)
        if top.size < 2:
            self.last_poses, self.last_scores = np.zeros((0, 3)), np.zeros(0)
            return 0.0
        poses = np.empty((top.size, 3))
        for k, c in enumerate(top):
            sel = cell == c
            wk = w[sel] / w[sel].sum()
            poses[k, :2] = wk @ np.asarray(xy)[sel]
            poses[k, 2] = np.arctan2(wk @ np.sin(yaw[sel]), wk @ np.cos(yaw[sel]))
        warped = [self.field_map.view_at(*p) for p in poses]
        d = self.ground.teacher_descriptors(np.stack([view] + warped))     # (1 + M, D)
        scores = d[1:] @ d[0]                                               # (M,)
        self.last_poses, self.last_scores = poses, scores
        if not np.all(np.isfinite(scores)):      # no evidence rather than killing a place
            return 0.0
        ll_cell = self.measurement.log_likelihood(scores)
        # every particle outside the checked cells: as good as the worst checked one
        lut = np.full(int(cell.max()) + 1, ll_cell.min())
        lut[top] = ll_cell
        return lut[cell]
