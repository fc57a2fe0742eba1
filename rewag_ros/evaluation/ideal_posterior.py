"""
Ideal posterior of a drive: what an exact Bayes filter with the same likelihood would say.

A particle filter approximates ``p(x_k | z_1..k)``; with 30,000 particles over a city it loses
or keeps small far-away modes by chance, so two filter seeds on the same drive can converge ten
updates apart. `IdealPosterior` computes the posterior itself on a dense set of hypotheses, for
an offline evaluation where the truth is known, so a user can tell a filter that is slow by bad
luck from evidence that is still ambiguous.

Hypotheses are the **true path shifted by a constant offset** ``D`` (within ``radius_m`` of the
true start). With the compass heading known, a wrong place the filter could lock onto is such a
shifted path (particles all move by the same odometry), so this is the filter's hypothesis space
without motion noise: ``D = 0`` is the truth, every other ``D`` a wrong place. Per update ``k``::

    log post_k(D) = log prior(D) + sum_{j <= k} [log p(z_j | truth_j + D, psi_j)
                                                 - penalty * offroad(truth_j + D)]

with the localizer's own measurement model (sigma, outlier mixture) on the pose-aware similarity
at ``truth_j + D`` with the compass heading ``psi_j``, its drivable penalty, and the prior of the
evaluation's Gaussian start (restricted like the filter's start: to the drivable map and along
the heading when those options are on). Reported per update: RMS spread and error of the
posterior mean (m), and the weight within one tile of the truth; ``convergence_step`` uses the
filter's rule (first spread below the tile size).

Two resolutions and a random phase, so that the grid does not favour the truth:

* the network's similarity is smooth over metres; it is evaluated once per cell of a
  ``spacing_m`` lattice and shared by the cell's offsets;
* the road map is binary on 2 m cells, so its terms (start support, penalty) are evaluated at
  ``subgrid`` x ``subgrid`` offsets per cell (1 m with the defaults);
* the lattice is shifted by a random phase (``grid_phase: random``, drawn from the filter
  seed), so the truth is not a lattice point. With the lattice on the truth (``grid_phase:
  truth``, ``subgrid: 1``: the first version) the truth's path lay exactly on the road and was
  scored at its own pose, while a wrong place got the nearest 5 m lattice offset: on the city's
  drive 2 the lattice offset nearest a place 1.9 km off leaves the road in 11 of 45 updates,
  and an offset 4 m away stays on it throughout.

It is an idealisation in one way: the hypotheses follow the exact true path shape, while the
filter's particles follow noisy odometry. Cost per update: one ``ground_similarity`` call over
the cells and one drivable-map lookup over their offsets (doc/city.md quotes the times).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rewag_ros.base.errors import ConfigError

GRID_PHASES = ('random', 'truth')


@dataclass(frozen=True)
class IdealPosteriorConfig:
    """Hypothesis grid of `IdealPosterior` (offsets of the whole true path, metres)."""

    spacing_m: float = 5.0      # similarity lattice
    subgrid: int = 5            # map-term offsets per cell and axis (spacing_m / subgrid apart)
    grid_phase: str = 'random'  # random: lattice shifted off the truth (filter seed) | truth
    radius_m: float = 3500.0
    max_updates: int = 80       # the posterior is computed for the first updates only (0: all)

    def __post_init__(self):
        if not self.spacing_m > 0 or not self.radius_m > self.spacing_m:
            raise ConfigError(f'ideal posterior needs spacing_m > 0 and radius_m > spacing_m, '
                              f'got {self.spacing_m}, {self.radius_m}')
        if self.max_updates < 0:
            raise ConfigError(f'max_updates must be >= 0, got {self.max_updates}')
        if not 1 <= self.subgrid <= 10:
            raise ConfigError(f'subgrid must be in [1, 10], got {self.subgrid}')
        if self.grid_phase not in GRID_PHASES:
            raise ConfigError(f'grid_phase {self.grid_phase!r} unknown; valid: '
                              f'{list(GRID_PHASES)}')


class IdealPosterior:
    """Accumulates the shifted-path posterior update by update (see module docstring)."""

    def __init__(self, cfg: IdealPosteriorConfig, loc, init_mean_xy, init_std_m: float):
        if not init_std_m > 0:
            raise ConfigError('the ideal posterior needs a Gaussian start (init_std_m > 0)')
        self.cfg = cfg
        self.loc = loc
        self.mean = np.asarray(init_mean_xy, float)
        self.std = float(init_std_m)
        self.phase = np.zeros(2)
        if cfg.grid_phase == 'random':
            rng = np.random.default_rng(getattr(loc.cfg, 'seed', 0))
            self.phase = rng.uniform(-0.5, 0.5, 2) * cfg.spacing_m
        self.cells: np.ndarray | None = None     # (C, 2) similarity lattice offsets
        self.offsets: np.ndarray | None = None   # (H, 2) hypotheses, H >= C
        self.cell_of: np.ndarray | None = None   # (H,) index into cells
        self.log_prior: np.ndarray | None = None  # (H,)
        self.log_map: np.ndarray | None = None   # (H,) summed map terms
        self.log_sim: np.ndarray | None = None   # (C,) summed measurement terms
        self.rows: list[dict] = []

    def _start(self, truth: np.ndarray) -> None:
        s, n, r = self.cfg.spacing_m, self.cfg.subgrid, self.cfg.radius_m
        g = np.arange(-r - s, r + s + 1e-9, s)
        gx, gy = np.meshgrid(g, g)
        cells = np.column_stack([gx.ravel(), gy.ravel()]) + self.phase          # (C0, 2)
        cells = cells[np.hypot(cells[:, 0], cells[:, 1]) <= r + s]
        u = ((np.arange(n) + 0.5) / n - 0.5) * s
        ux, uy = np.meshgrid(u, u)
        sub = np.column_stack([ux.ravel(), uy.ravel()])                          # (n*n, 2)
        d = (cells[:, None, :] + sub[None]).reshape(-1, 2)                       # (C0*n*n, 2)
        cell_of = np.repeat(np.arange(len(cells)), len(sub))
        keep = np.hypot(d[:, 0], d[:, 1]) <= r
        keep[keep] = self.loc.filter.inside(truth + d[keep])
        if self.loc.road_prior:
            keep[keep] = self.loc.start_support(truth + d[keep])   # where the filter starts
        used, self.cell_of = np.unique(cell_of[keep], return_inverse=True)
        self.cells = cells[used]
        self.offsets = d[keep]
        self.log_prior = -np.sum((truth + self.offsets - self.mean) ** 2, axis=1) / (
            2 * self.std ** 2)
        self.log_map = np.zeros(len(self.offsets))
        self.log_sim = np.zeros(len(self.cells))

    def add(self, base, truth_xy, heading_yaw: float) -> dict | None:
        """Multiply in one frame (its ``ground_base``) at the true position ``(2,)``."""
        if self.cfg.max_updates and len(self.rows) >= self.cfg.max_updates:
            return None
        truth = np.asarray(truth_xy, float)
        if self.offsets is None:
            self._start(truth)
        sim = self.loc.similarity_at(base, truth + self.cells, heading_yaw)
        self.log_sim += self.loc.measurement.log_likelihood(sim, np.isfinite(sim))
        self.log_map += self.loc.map_log_likelihood(truth + self.offsets)
        row = self.summary()
        self.rows.append(row)
        return row

    @property
    def log_post(self) -> np.ndarray:
        """Unnormalised log-posterior ``(H,)`` of the hypotheses ``offsets``."""
        return self.log_prior + self.log_map + self.log_sim[self.cell_of]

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
        started = self.offsets is not None
        return {'convergence_step': conv, 'converged_spread_m': float(converged_spread_m),
                'updates': len(self.rows),
                'hypotheses': len(self.offsets) if started else 0,
                'similarity_cells': len(self.cells) if started else 0,
                'spacing_m': self.cfg.spacing_m, 'subgrid': self.cfg.subgrid,
                'grid_phase_m': self.phase.tolist(), 'radius_m': self.cfg.radius_m,
                'spread_m': spread, 'error_m': [r['error_m'] for r in self.rows],
                'weight_near_truth': [r['weight_near_truth'] for r in self.rows]}
