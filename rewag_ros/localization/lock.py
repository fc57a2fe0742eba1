"""
Lock monitoring: does the evidence still support the filter's estimate? If not, say so and recover.

States (`STATES`, in `Estimate.state` and on ``/diagnostics``):

* ``global_search``: since the (re-)initialisation the cloud has not yet collapsed below
  ``converged_spread_m`` (the tile size);
* ``tracking``: it has, the evidence since then confirmed it (``lock_confirm_nats`` in its
  favour) and nothing has contradicted it since;
* ``lost``: a lock was contradicted; part of the cloud was re-spread over the map and the filter
  searches again until it collapses onto a place (then ``tracking``).

Evidence per update (`LockMonitor.evidence`): with the calibration's per-observation
log-likelihood ratio ``r(s) = log p(s | true pose) - log p(s | far wrong pose)``
(`rewag_ros.localization.calibration.Calibration.log_ratio`), the prior-weighted mean over the
predicted cloud ``e_k = looks * sum_i w_i r(s_i)`` (``looks``: the calibrated independent looks
per update), in nats: positive when the cloud sees what a camera at the truth sees, negative
when it sees what a wrong place sees. While tracking, a CUSUM test accumulates the evidence
against the lock, ``S_k = max(0, S_{k-1} - e_k)``; a lock that stays right keeps ``S`` near 0,
a contradicted one (kidnapping, a wrong lock) makes it grow by ``|e_k|`` per update. The same
test runs on a collapsed cloud before it is confirmed (the sum of its evidence since it
collapsed must reach ``lock_confirm_nats``), so a wrong lock can be caught before it is
claimed.

What it changes:

* the reported covariance (`LockMonitor.apply`) is the particles' covariance plus
  ``(S / alarm) * (2 * converged_spread_m)^2 I``: the more the evidence contradicts the lock,
  the wider the pose published on ``~/pose``; a collapsed cloud not yet confirmed gets
  ``converged_spread_m^2 I`` more. ``converged`` also needs ``tracking`` and the inflated spread
  below ``converged_spread_m``, so neither an unconfirmed nor a contradicted lock (from
  ``S > alarm / 8`` on) is reported converged;
* at ``S >= alarm`` (``lock_alarm_nats``) the state becomes ``lost`` and the filter re-spreads
  ``lock_respread_fraction`` of its particles over the map (`ParticleFilter.respread`), keeping
  the rest where they were: a right lock wrongly doubted re-collapses from the kept particles,
  a wrong one is out-weighed by the re-spread particles at the truth.

Without a calibration there is no ``r(s)``: the state then only goes ``global_search`` ->
``tracking`` on the spread, and is never ``lost``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rewag_ros.base.errors import ConfigError, ShapeError

STATES = ('global_search', 'tracking', 'lost')


@dataclass(frozen=True)
class LockConfig:
    """CUSUM alarm and confirmation (nats; alarm 0: off), fraction re-spread on a lost lock."""

    alarm_nats: float
    respread_fraction: float
    confirm_nats: float

    def __post_init__(self):
        if self.alarm_nats < 0 or self.confirm_nats < 0:
            raise ConfigError(f'lock alarm_nats and confirm_nats must be >= 0, got '
                              f'{self.alarm_nats}, {self.confirm_nats}')
        if not 0.0 < self.respread_fraction <= 1.0:
            raise ConfigError(f'lock respread_fraction must be in (0, 1], got '
                              f'{self.respread_fraction}')


class LockMonitor:
    """State machine + CUSUM of the module docstring (one per filter)."""

    def __init__(self, cfg: LockConfig, converged_spread_m: float):
        self.cfg = cfg
        self.converged_spread_m = float(converged_spread_m)
        self.reset()
        self.n_lost = 0

    def reset(self) -> None:
        """Back to ``global_search`` (after a (re-)initialisation of the particles)."""
        self.state = 'global_search'
        self.cusum = self.support = 0.0
        self.collapsed = False
        self.last_evidence = float('nan')

    @property
    def enabled(self) -> bool:
        """Whether contradicted locks are detected (``alarm_nats > 0``)."""
        return self.cfg.alarm_nats > 0

    @staticmethod
    def evidence(log_w, log_ratio, looks: float) -> float:
        """
        Prior log-weights ``(N,)`` + per-particle log-ratios ``(N,)`` -> ``e_k`` (nats).

        Particles without a ratio (NaN: outside the DB) are left out; none left: 0.
        """
        log_w = np.asarray(log_w, dtype=np.float64)
        r = np.asarray(log_ratio, dtype=np.float64)
        if log_w.shape != r.shape or r.ndim != 1:
            raise ShapeError(f'log-weights and log-ratios must both be (N,), got {log_w.shape}, '
                             f'{r.shape}')
        ok = np.isfinite(r) & np.isfinite(log_w)
        if not ok.any():
            return 0.0
        w = np.exp(log_w[ok] - log_w[ok].max())
        return float(looks * np.dot(w, r[ok]) / w.sum())

    def observe(self, evidence: float, spread_m: float) -> bool:
        """
        One update: the evidence ``e_k`` and the particles' RMS spread after the update.

        Returns True when the lock was just lost (the caller re-spreads the particles).
        """
        self.last_evidence = float(evidence)
        collapsed = self.collapsed = bool(spread_m < self.converged_spread_m)
        if not self.enabled:
            if collapsed:
                self.state = 'tracking'
            return False
        e = float(evidence) if np.isfinite(evidence) else 0.0
        if self.state == 'tracking' or collapsed:
            self.cusum = max(0.0, self.cusum - e)
            if self.state != 'tracking':
                self.support += e
        else:                             # a wide cloud: no lock to judge yet
            self.cusum = self.support = 0.0
        if self.cusum >= self.cfg.alarm_nats:
            self.state, self.cusum, self.support = 'lost', 0.0, 0.0
            self.n_lost += 1
            return True
        if self.state != 'tracking' and collapsed and self.support >= self.cfg.confirm_nats:
            self.state, self.cusum = 'tracking', 0.0
        return False

    @property
    def inflation_var(self) -> float:
        """
        Variance (m^2, per axis) added to the reported covariance.

        Grows with the CUSUM; a collapsed cloud not yet confirmed also gets one tile squared.
        """
        if not self.enabled:
            return 0.0
        L = self.converged_spread_m
        var = self.cusum / self.cfg.alarm_nats * (2.0 * L) ** 2
        return var + (L * L if self.state != 'tracking' and self.collapsed else 0.0)

    def apply(self, est):
        """Return the `Estimate` ``est`` with the inflated covariance, spread, state, converged."""
        import dataclasses
        cov = est.cov + self.inflation_var * np.eye(2)
        spread = float(np.sqrt(max(np.trace(cov), 0.0)))
        return dataclasses.replace(
            est, cov=cov, spread_m=spread, state=self.state,
            converged=bool(self.state == 'tracking' and spread < self.converged_spread_m))


def monitored_update(pf, monitor: LockMonitor, log_likelihood, log_ratio, looks: float,
                     respread_fraction: float) -> bool:
    """
    One filter update under the lock monitor (the `Localizer`'s, and the tests' synthetic ones).

    ``log_likelihood`` ``(N,)`` weights the particles of ``pf`` (a `ParticleFilter`);
    ``log_ratio`` ``(N,)`` (`Calibration.log_ratio` of their similarities, or None: no
    monitoring) gives the evidence, taken over the prior weights before the update. A lost lock
    re-spreads ``respread_fraction`` of the particles. Returns True if the filter resampled.
    """
    evidence = 0.0 if log_ratio is None else LockMonitor.evidence(pf.log_w, log_ratio, looks)
    resampled = pf.update(log_likelihood)
    if monitor.observe(evidence if log_ratio is not None else float('nan'),
                       pf.estimate().spread_m):
        pf.respread(respread_fraction)
        resampled = True
    return resampled
