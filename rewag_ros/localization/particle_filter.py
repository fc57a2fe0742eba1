"""
Sampling-importance-resampling particle filter over 2-D position (+ per-particle heading).

State per particle ``i``: position ``xy[i] = (east, north)`` metres in the map frame, heading
``yaw[i]`` (ENU yaw, rad; scattered around the compass heading by the motion model) and a
log-weight. The filter itself knows nothing about images: `update` takes per-particle
log-likelihoods (from `rewag_ros.localization.measurement`), so it can be tested on any synthetic
likelihood with known truth.

Resampling: systematic (default) whenever ``ESS < resample_threshold * N``. Optional
roughening (``roughening_m > 0``, the regularised particle filter): after each resampling every
particle moves by ``N(0, roughening_m^2 I)``, so duplicated particles spread out again and a mode
can find the exact offset where its similarity peaks (off by default).

Random-particle injection (optional, AMCL's ``recovery_alpha_slow/fast``, Thrun et al.,
*Probabilistic Robotics*, Augmented MCL): after each update the prior-weighted mean measurement
likelihood ``w_avg = sum_i w_i p(z | x_i)`` feeds two exponential averages
``w_slow += alpha_slow (w_avg - w_slow)`` and ``w_fast += alpha_fast (w_avg - w_fast)`` with
``0 <= alpha_slow << alpha_fast``. When the filter resamples, each new particle is replaced with
probability ``max(0, 1 - w_fast / w_slow)`` by one drawn uniformly over the map bounds: when the
short-term likelihood collapses relative to the long-term one (kidnapping, divergence),
fresh hypotheses enter. While that probability is positive the filter resamples at every update
even if the ESS is high (a kidnapped filter sees uniformly bad likelihoods, which leave the ESS
untouched). Both alphas 0 (default) disables it, as in AMCL.

Support (optional, ``support``: points ``(K, 2)`` -> bool ``(K,)``): where the robot can be,
e.g. the drivable area. Initial, re-initialised and injected particles are drawn from their
distribution *restricted* to it (rejection sampling), as AMCL draws its global initialisation
from the map's free cells only. With 30 % of a city drivable that is about three times the
particle density where the robot can actually be, at no cost per update. It changes no weight.
If the restricted distribution is nearly empty (an initial pose off every road), the draws
that could not be placed after ``SUPPORT_ROUNDS`` rounds come from the unrestricted
distribution and are counted in ``init_shortfall`` (never silently dropped).

Initial sampler (``init_sampler``, `INIT_SAMPLERS`): ``random`` draws the initial, re-initialised
and injected points i.i.d. from the generator; ``sobol`` maps a scrambled Sobol sequence (seeded
from the filter's generator, so runs stay deterministic) through the Gaussian's inverse CDF or the
bounds. A low-discrepancy set leaves no holes or clumps, so the particle nearest any given point
(the truth) is closer for the same N; the rejection rounds continue the same sequence, so the
points kept on the support stay evenly spread there. The weights are unchanged (equal): it is the
same distribution, sampled with less variance (randomised quasi-Monte Carlo).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rewag_ros.base.errors import ConfigError, GeometryError, ShapeError, check_registry
from rewag_ros.base.frames import wrap_angle
from rewag_ros.localization import resampling
from rewag_ros.localization.motion import MotionModel
from rewag_ros.localization.point_estimate import ESTIMATES, point_weights

SUPPORT_ROUNDS = 64   # rejection-sampling rounds before falling back to the unrestricted draw
INIT_SAMPLERS = ('random', 'sobol')


def check_init_sampler(name: str) -> str:
    """Return ``name`` if it is one of `INIT_SAMPLERS`, else raise `ConfigError` listing them."""
    if name not in INIT_SAMPLERS:
        raise ConfigError(f'init_sampler {name!r} unknown; valid: {list(INIT_SAMPLERS)}')
    return name


@dataclass(frozen=True)
class Estimate:
    """Filter summary: weighted mean ``(2,)``, covariance ``(2, 2)``, circular mean yaw, spread."""

    mean: np.ndarray
    cov: np.ndarray
    yaw: float
    spread_m: float
    converged: bool
    ess: float
    n_particles: int
    state: str = 'global_search'   # global_search | tracking | lost (localization.lock)
    yaw_var: float = 0.0           # weighted variance of the headings around ``yaw`` (rad^2)

    def to_dict(self) -> dict:
        """JSON-safe dict."""
        return {'mean': [float(v) for v in self.mean],
                'cov': [[float(v) for v in row] for row in self.cov],
                'yaw': float(self.yaw), 'spread_m': float(self.spread_m),
                'converged': bool(self.converged), 'ess': float(self.ess),
                'n_particles': int(self.n_particles), 'state': self.state,
                'yaw_var': float(self.yaw_var)}


def _check_bounds(bounds) -> tuple[float, float, float, float]:
    b = tuple(float(v) for v in bounds)
    if len(b) != 4 or not (b[2] > b[0] and b[3] > b[1]):
        raise GeometryError(f'bounds must be (xmin, ymin, xmax, ymax) with max > min, got {b}')
    return b


class ParticleFilter:
    """
    ``n_particles`` particles over ``bounds = (xmin, ymin, xmax, ymax)`` (metres, map frame).

    ``converged_spread_m``: `Estimate.converged` is true when the RMS spread is below it (the
    tile size). ``resample_threshold`` is a fraction of N. Seeded with ``seed`` (or a Generator).
    Every setting is required: their defaults and descriptions are `LocalizerConfig`'s fields.
    """

    def __init__(self, bounds, n_particles: int, *, motion: MotionModel,
                 resample_threshold: float, resampler: str, alpha_slow: float,
                 alpha_fast: float, roughening_m: float, converged_spread_m: float,
                 init_sampler: str, seed: int | np.random.Generator,
                 support: Callable[[np.ndarray], np.ndarray] | None = None,
                 estimate: str = 'cluster'):
        if n_particles < 1:
            raise ConfigError(f'n_particles must be >= 1, got {n_particles}')
        if not 0.0 <= resample_threshold <= 1.0:
            raise ConfigError(f'resample_threshold must be in [0, 1], got {resample_threshold}')
        if alpha_slow < 0 or alpha_fast < 0 or (alpha_slow > 0 and alpha_fast <= alpha_slow):
            raise ConfigError('need 0 <= alpha_slow < alpha_fast (or both 0), got '
                              f'{alpha_slow}, {alpha_fast}')
        if roughening_m < 0:
            raise ConfigError(f'roughening_m must be >= 0, got {roughening_m}')
        check_registry(resampling.RESAMPLERS, resampler, 'resampler')
        self.init_sampler = check_init_sampler(init_sampler)
        check_registry(ESTIMATES, estimate, 'estimate')
        self.estimate_mode = estimate
        self.bounds = _check_bounds(bounds)
        self.n = int(n_particles)
        self.motion = motion
        self.resample_threshold = float(resample_threshold)
        self.resampler = resampler
        self.alpha_slow = float(alpha_slow)
        self.alpha_fast = float(alpha_fast)
        self.roughening_m = float(roughening_m)
        self.converged_spread_m = float(converged_spread_m)
        self.rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.support = support
        self.init_shortfall = 0
        self.xy = np.zeros((self.n, 2))
        self.yaw = np.zeros(self.n)
        self.log_w = np.full(self.n, -np.log(self.n))
        self.w_slow = 0.0
        self.w_fast = 0.0
        self.n_updates = 0
        self.n_resamples = 0
        self.n_injected = 0
        self.n_respread = 0
        self.n_all_outside = 0
        self.initialize_uniform()

    # ---- initialisation -------------------------------------------------------------------
    def _reset_weights(self) -> None:
        self.log_w = np.full(self.n, -np.log(self.n))
        self.w_slow = self.w_fast = 0.0

    def _source(self, transform: Callable[[np.ndarray], np.ndarray],
                rng_draw: Callable[[int], np.ndarray]) -> Callable[[int], np.ndarray]:
        """``m`` -> ``(m, 2)`` points: ``rng_draw`` (random), or Sobol mapped by ``transform``."""
        if self.init_sampler == 'random':
            return rng_draw
        from scipy.stats import qmc
        sobol = qmc.Sobol(d=2, scramble=True, rng=self.rng)

        def draw(m):
            with warnings.catch_warnings():
                # Balance is exact only for power-of-two prefixes; the rejection rounds need
                # arbitrary counts, and any prefix of the sequence is still low-discrepancy.
                warnings.simplefilter('ignore', UserWarning)
                u = sobol.random(m)
            return transform(np.clip(u, 1e-12, 1.0 - 1e-12))
        return draw

    def _draw(self, draw: Callable[[int], np.ndarray], k: int,
              restrict: bool = True) -> np.ndarray:
        """``k`` points ``(k, 2)`` from ``draw``, restricted to the support when there is one."""
        if self.support is None or not restrict:
            return draw(k)
        parts, have = [], 0
        for _ in range(SUPPORT_ROUNDS):
            xy = draw(k)
            xy = xy[np.asarray(self.support(xy), dtype=bool)][:k - have]
            parts.append(xy)
            have += len(xy)
            if have == k:
                break
        self.init_shortfall = k - have
        if have < k:
            parts.append(draw(k - have))
        return np.concatenate(parts)

    def _uniform_xy(self, k: int) -> np.ndarray:
        xmin, ymin, xmax, ymax = self.bounds

        def rng_draw(m):
            return np.column_stack([self.rng.uniform(xmin, xmax, m),
                                    self.rng.uniform(ymin, ymax, m)])
        lo, span = np.array([xmin, ymin]), np.array([xmax - xmin, ymax - ymin])
        return self._draw(self._source(lambda u: lo + u * span, rng_draw), k)

    def initialize_uniform(self, yaw: float = 0.0) -> None:
        """Spread the particles uniformly over the bounds, equal weights."""
        self.xy = self._uniform_xy(self.n)
        self.yaw = np.full(self.n, float(yaw))
        self._reset_weights()

    def initialize_gaussian(self, mean_xy, cov, yaw: float = 0.0, restrict: bool = True) -> None:
        """Draw particles from ``N(mean_xy (2,), cov (2, 2))`` (on the support), equal weights."""
        mean_xy = np.asarray(mean_xy, dtype=float)
        cov = np.asarray(cov, dtype=float)
        if mean_xy.shape != (2,) or cov.shape != (2, 2):
            raise ShapeError(f'mean must be (2,) and cov (2, 2), got {mean_xy.shape}, {cov.shape}')
        if not (np.all(np.isfinite(mean_xy)) and np.all(np.isfinite(cov))):
            raise GeometryError('Gaussian initialisation needs a finite mean and covariance')
        cov = 0.5 * (cov + cov.T)
        evals, evecs = np.linalg.eigh(cov)
        if evals.min() < -1e-9 * max(1.0, evals.max()):
            raise GeometryError(f'covariance is not positive semi-definite: eigenvalues {evals}')
        root = evecs * np.sqrt(np.clip(evals, 0.0, None))
        from scipy.special import ndtri
        source = self._source(lambda u: mean_xy + ndtri(u) @ root.T,
                              lambda m: mean_xy + self.rng.standard_normal((m, 2)) @ root.T)
        self.xy = self._draw(source, self.n, restrict)
        self.yaw = np.full(self.n, float(yaw))
        self._reset_weights()

    def initialize_pose(self, xy, yaw: float = 0.0, std_m: float = 0.0) -> None:
        """
        Put every particle at ``xy (2,)`` (isotropic ``std_m`` scatter), equal weights.

        An explicit pose is trusted as given: it is not restricted to the support.
        """
        self.initialize_gaussian(xy, np.eye(2) * float(std_m) ** 2, yaw, restrict=False)

    # ---- prediction / update ----------------------------------------------------------------
    def predict(self, d_map, distance_m: float, heading_yaw: float) -> None:
        """Move by the accumulated map-frame displacement ``d_map (2,)`` (see `MotionModel`)."""
        self.xy, self.yaw = self.motion.sample(self.xy, d_map, distance_m, heading_yaw, self.rng)

    def inside(self, xy: np.ndarray | None = None) -> np.ndarray:
        """Bool ``(N,)``: particle (or given point ``(N, 2)``) lies inside the bounds."""
        xy = self.xy if xy is None else np.asarray(xy, dtype=float)
        xmin, ymin, xmax, ymax = self.bounds
        return (xy[:, 0] >= xmin) & (xy[:, 0] < xmax) & (xy[:, 1] >= ymin) & (xy[:, 1] < ymax)

    def update(self, log_likelihood) -> bool:
        """
        Multiply in per-particle likelihoods ``(N,)`` (log); resample if needed.

        Particles outside the bounds get ``-inf``. If no particle keeps a finite weight the
        filter is lost: it is re-initialised uniformly over the bounds (counted in
        ``n_all_outside``). Returns True if it resampled.
        """
        log_l = np.asarray(log_likelihood, dtype=np.float64)
        if log_l.shape != (self.n,):
            raise ShapeError(f'log-likelihood must have shape ({self.n},), got {log_l.shape}')
        if np.isnan(log_l).any():
            raise ShapeError('log-likelihood contains NaN')
        log_l = np.where(self.inside(), log_l, -np.inf)
        self.n_updates += 1
        post = self.log_w + log_l
        if not np.isfinite(post).any():
            self.n_all_outside += 1
            self.initialize_uniform(float(np.median(self.yaw)))
            return False
        # Augmented-MCL running averages of the prior-weighted mean likelihood.
        if self.alpha_slow > 0:
            w_avg = float(np.exp(resampling.log_mean_exp(
                resampling.normalize_log_weights(self.log_w) + log_l) + np.log(self.n)))
            self.w_slow = w_avg if self.w_slow == 0 else \
                self.w_slow + self.alpha_slow * (w_avg - self.w_slow)
            self.w_fast = w_avg if self.w_fast == 0 else \
                self.w_fast + self.alpha_fast * (w_avg - self.w_fast)
        self.log_w, ess = resampling.normalize_with_ess(post)
        if ess < self.resample_threshold * self.n or self.injection_probability > 0:
            self.resample()
            return True
        return False

    @property
    def injection_probability(self) -> float:
        """``max(0, 1 - w_fast / w_slow)`` (0 when injection is disabled)."""
        if self.alpha_slow <= 0 or self.w_slow <= 0:
            return 0.0
        return max(0.0, 1.0 - self.w_fast / self.w_slow)

    def resample(self) -> None:
        """Resample with the configured scheme, injecting random particles if enabled."""
        idx = resampling.resample(self.resampler, self.log_w, self.rng, self.n)
        self.xy = np.take(self.xy, idx, axis=0)     # ~10x faster than xy[idx] for (N, 2)
        self.yaw = np.take(self.yaw, idx)
        if self.roughening_m > 0:
            self.xy = self.xy + self.roughening_m * self.rng.standard_normal(self.xy.shape)
        p_inject = self.injection_probability
        if p_inject > 0:
            mask = self.rng.random(self.n) < p_inject
            k = int(mask.sum())
            if k:
                self.xy[mask] = self._uniform_xy(k)
                self.n_injected += k
        self.log_w = np.full(self.n, -np.log(self.n))
        self.n_resamples += 1

    def respread(self, fraction: float) -> int:
        """
        Resample, then redraw ``fraction`` of the particles uniformly over the bounds.

        The redrawn particles come from the start distribution (on the support when there is
        one) and keep their headings; the rest stay where the weights put them. Equal weights
        after. Returns how many were redrawn (counted in ``n_respread``).
        """
        idx = resampling.resample(self.resampler, self.log_w, self.rng, self.n)
        self.xy, self.yaw = np.take(self.xy, idx, axis=0), np.take(self.yaw, idx)
        mask = self.rng.random(self.n) < float(fraction)
        k = int(mask.sum())
        if k:
            self.xy[mask] = self._uniform_xy(k)
        self.log_w = np.full(self.n, -np.log(self.n))
        self.w_slow = self.w_fast = 0.0
        self.n_respread += k
        return k

    # ---- summaries --------------------------------------------------------------------------
    def weights(self) -> np.ndarray:
        """Normalised weights ``(N,)``."""
        return np.exp(self.log_w)

    def ess(self) -> float:
        """Effective sample size in [1, N]."""
        return resampling.effective_sample_size(self.log_w)

    def estimate(self) -> Estimate:
        """
        Pose (`point_estimate`), covariance and RMS spread of the whole cloud about it, heading.

        The heading is the circular mean over the same particles as the position; its variance,
        like the covariance, is the whole cloud's about it.
        """
        w = self.weights()
        wp = point_weights(self.estimate_mode, self.xy, w, self.converged_spread_m)
        x, y = self.xy[:, 0], self.xy[:, 1]
        mean = np.array([wp @ x, wp @ y])
        dx, dy = x - mean[0], y - mean[1]
        wdx = w * dx                  # three dot products, no (N, 2) temporaries
        cxy = float(wdx @ dy)
        cov = np.array([[wdx @ dx, cxy], [cxy, (w * dy) @ dy]])
        spread = float(np.sqrt(max(np.trace(cov), 0.0)))
        # float32 trig is SIMD-vectorised (~100x faster than numpy's float64 sin/cos here).
        y32, w32 = self.yaw.astype(np.float32), wp.astype(np.float32)
        yaw = float(wrap_angle(np.arctan2(np.dot(w32, np.sin(y32)), np.dot(w32, np.cos(y32)))))
        two_pi = np.float32(2.0 * np.pi)
        dev = y32 - np.float32(yaw)
        dev -= two_pi * np.rint(dev / two_pi)        # wrap to [-pi, pi]; rint is vectorised
        return Estimate(mean=mean, cov=cov, yaw=yaw, spread_m=spread,
                        converged=bool(spread < self.converged_spread_m),
                        ess=self.ess(), n_particles=self.n,
                        yaw_var=float(np.dot(w.astype(np.float32), dev * dev)))
