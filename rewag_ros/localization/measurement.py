"""
Gaussian measurement model on the network's cosine similarities.

For particle ``i`` the pose-aware network gives the cosine similarity ``s_i in [-1, 1]`` between
the frame's ground embedding (conditioned on the particle's pose in its tile) and its tile's
satellite embedding. A perfect match has ``s = 1``, so the likelihood is a Gaussian on the
distance from 1 (as in WAG/ReWAG)::

    p(z | x_i) = exp(-(1 - s_i)^2 / (2 sigma^2))          log p = -(1 - s_i)^2 / (2 sigma^2)

``sigma`` (`LocalizerConfig.measurement_sigma`, cosine units) sets how peaked the posterior is.
When similarities are well below 1 the log-likelihood is nearly linear in ``s`` with slope
``(1 - s) / sigma^2``. Consecutive frames (10 m apart, mostly the same tile) are far from
independent, so a small sigma over-counts them: on the 256 x 256-tile city with the shipped model
and the default resample threshold (doc/city.md) sigma = 0.3 localised 24 of 24 runs and 0.25
locked 1 of 8 runs of one drive onto a wrong place; with the old threshold 0.5, 0.2 locked 2 of 5
of that drive; smaller sigma converges sooner when it is right.
Particles outside the tile database have no satellite evidence and get ``log p = -inf`` (zero
weight).

Optional outlier mixture (``outlier_weight = z > 0``, AMCL's ``z_rand`` idea): a frame may be
useless (a truck in front of the camera, a view the network gets wrong), so::

    p(z | x_i) = (1 - z) exp(-(1 - s_i)^2 / (2 sigma^2)) + z

bounds what one bad frame can cost the true pose at ``log z`` below the best particle.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rewag_ros.base.errors import ConfigError, ShapeError


@dataclass(frozen=True)
class GaussianMeasurementModel:
    """``log p(z | x) = -(1 - s)^2 / (2 sigma^2)`` on cosine similarities ``s`` (+ outliers)."""

    sigma: float             # defaults: LocalizerConfig.measurement_sigma / measurement_outlier
    outlier_weight: float

    def __post_init__(self):
        if not self.sigma > 0:
            raise ConfigError(f'measurement sigma must be > 0, got {self.sigma}')
        if not 0.0 <= self.outlier_weight < 1.0:
            raise ConfigError(f'measurement outlier_weight must be in [0, 1), got '
                              f'{self.outlier_weight}')

    def log_likelihood(self, similarity, valid=None) -> np.ndarray:
        """
        Similarities ``(N,)`` (+ optional bool mask ``(N,)``) -> log-likelihoods ``(N,)``.

        Entries with ``valid == False`` or a non-finite similarity get ``-inf``.
        """
        s = np.asarray(similarity, dtype=np.float64)
        if s.ndim != 1:
            raise ShapeError(f'similarities must have shape (N,), got {s.shape}')
        out = -np.square(1.0 - s) / (2.0 * self.sigma ** 2)
        if self.outlier_weight > 0:
            z = self.outlier_weight
            with np.errstate(invalid='ignore'):
                out = np.logaddexp(np.log1p(-z) + out, np.log(z))
        bad = ~np.isfinite(out)
        if valid is not None:
            valid = np.asarray(valid, dtype=bool)
            if valid.shape != s.shape:
                raise ShapeError(f'valid mask must have shape {s.shape}, got {valid.shape}')
            bad |= ~valid
        out[bad] = -np.inf
        return out
