"""
Ideal posterior of a drive: what an exact Bayes filter with the same likelihood would say.

A particle filter approximates ``p(x_k | z_1..k)``; with 30,000 particles over a city it loses
or keeps small far-away modes by chance, so two filter seeds on the same drive can converge ten
updates apart. `IdealPosterior` computes the posterior itself on a dense set of hypotheses, for
an offline evaluation where the truth is known, so a user can tell a filter that is slow by bad
luck from evidence that is still ambiguous.

Hypotheses are the **true path shifted by a constant offset** ``D`` on a square grid
(``spacing_m``, within ``radius_m`` of the true start). With the compass heading known, a wrong
place the filter could lock onto is such a shifted path (particles all move by the same
odometry), so this is the filter's hypothesis space without motion noise: ``D = 0`` is the
truth, every other ``D`` a wrong place. Per update ``k`` and hypothesis ``D``::

    log post_k(D) = log prior(D) + sum_{j <= k} log p(z_j | truth_j + D, psi_j)

with the localizer's own measurement model (sigma, outlier mixture, drivable penalty) on the
pose-aware similarity at ``truth_j + D`` with the compass heading ``psi_j``, and the prior of
the evaluation's Gaussian start (restricted like the filter's start: to the drivable map and
along the heading when those options are on). Reported per update: RMS spread and error of the
posterior mean (m), and the weight within one tile of the truth; ``convergence_step`` uses the
filter's rule (first spread below the tile size).

It is an idealisation in one way: the hypotheses follow the exact true path shape, while the
filter's particles follow noisy odometry, so the ideal can only be as fast or faster. Cost:
one ``ground_similarity`` call over all hypotheses per update (221,469 at 5 m within
3.5 km of the start of the city's drive 2 with the road start: 0.7 s per update).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rewag_ros.core.errors import ConfigError


@dataclass(frozen=True)
class IdealPosteriorConfig:
    """Hypothesis grid of `IdealPosterior` (offsets of the whole true path, metres)."""

    spacing_m: float = 5.0
    radius_m: float = 3500.0
    max_updates: int = 80       # the posterior is computed for the first updates only (0: all)

    def __post_init__(self):
        if not self.spacing_m > 0 or not self.radius_m > self.spacing_m:
            raise ConfigError(f'ideal posterior needs spacing_m > 0 and radius_m > spacing_m, '
                              f'got {self.spacing_m}, {self.radius_m}')
        if self.max_updates < 0:
            raise ConfigError(f'max_updates must be >= 0, got {self.max_updates}')


class IdealPosterior:
    """Accumulates the shifted-path posterior update by update (see module docstring)."""

    def __init__(self, cfg: IdealPosteriorConfig, loc, init_mean_xy, init_std_m: float):
        if not init_std_m > 0:
            raise ConfigError('the ideal posterior needs a Gaussian start (init_std_m > 0)')
        self.cfg = cfg
        self.loc = loc
        self.mean = np.asarray(init_mean_xy, float)
        self.std = float(init_std_m)
        self.offsets: np.ndarray | None = None   # (H, 2)
        self.log_post: np.ndarray | None = None  # (H,)
        self.rows: list[dict] = []

    def _start(self, truth: np.ndarray) -> None:
        g = np.arange(-self.cfg.radius_m, self.cfg.radius_m + 1e-9, self.cfg.spacing_m)
        gx, gy = np.meshgrid(g, g)
        d = np.column_stack([gx.ravel(), gy.ravel()])
        d = d[np.hypot(d[:, 0], d[:, 1]) <= self.cfg.radius_m]
        xy = truth + d
        keep = self.loc.filter.inside(xy)
        if self.loc.cfg.init_on_drivable:
            keep &= self.loc.start_support(xy)   # where the filter starts (roads, heading)
        self.offsets = d[keep]
        self.log_post = -np.sum((xy[keep] - self.mean) ** 2, axis=1) / (2 * self.std ** 2)

    def add(self, base, truth_xy, heading_yaw: float) -> dict | None:
        """Multiply in one frame (its ``ground_base``) at the true position ``(2,)``."""
        if self.cfg.max_updates and len(self.rows) >= self.cfg.max_updates:
            return None
        truth = np.asarray(truth_xy, float)
        if self.offsets is None:
            self._start(truth)
        xy = truth + self.offsets
        sim = self.loc.similarity_at(base, xy, heading_yaw)
        ll = self.loc.measurement_log_likelihood(sim, np.isfinite(sim), xy)
        self.log_post = self.log_post + ll
        row = self.summary()
        self.rows.append(row)
        return row

    def summary(self) -> dict:
        """Spread, mean error and weight near the truth of the current posterior."""
        lp = self.log_post
        w = np.exp(lp - lp[np.isfinite(lp)].max())
        w /= w.sum()
        m = w @ self.offsets
        spread = float(np.sqrt(w @ np.sum((self.offsets - m) ** 2, axis=1)))
        near = np.hypot(self.offsets[:, 0], self.offsets[:, 1]) < self.loc.db.tile_size_m
        return {'update': len(self.rows) + 1, 'spread_m': spread,
                'error_m': float(np.hypot(*m)), 'weight_near_truth': float(w[near].sum())}

    def result(self, converged_spread_m: float) -> dict:
        """JSON-safe per-update arrays + ``convergence_step`` (first spread below the limit)."""
        spread = [r['spread_m'] for r in self.rows]
        conv = next((i + 1 for i, s in enumerate(spread) if s < converged_spread_m), None)
        return {'convergence_step': conv, 'converged_spread_m': float(converged_spread_m),
                'updates': len(self.rows),
                'hypotheses': 0 if self.offsets is None else len(self.offsets),
                'spacing_m': self.cfg.spacing_m, 'radius_m': self.cfg.radius_m,
                'spread_m': spread, 'error_m': [r['error_m'] for r in self.rows],
                'weight_near_truth': [r['weight_near_truth'] for r in self.rows]}
