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
test runs on a collapsed cloud before it is confirmed, so a wrong lock can be caught before it
is claimed.

Confirmation (``lock_confirm_nats``, counted as ``lock_support`` says, `SUPPORTS`):

* ``collapse``: the sum of the cloud's evidence since it collapsed must reach it;
* ``place`` (default): that, or the place's support. The reported place (the heaviest
  cluster, `rewag_ros.localization.point_estimate`) is followed from update to update while it
  stays within a tile of where it was. Its evidence is that of the predicted particles within
  1.5 tiles of it, summed as a one-sided CUSUM in its favour. A cloud whose heaviest cluster
  has sat at one place, seeing what the truth sees, while a remote remainder kept the spread
  above a tile is confirmed as soon as it collapses. The particles are the same either way:
  only the state, and so the reported covariance, changes.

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
from typing import TYPE_CHECKING

import numpy as np

from rewag_ros.base.errors import ConfigError, ShapeError, check_registry

if TYPE_CHECKING:
    from rewag_ros.localization.particle_filter import Estimate

STATES = ('global_search', 'tracking', 'lost')

SUPPORTS = {
    'place': 'evidence of the reported place since it became the estimate (the particles '
             'within 1.5 tiles of it), so a place found before the cloud collapses onto it '
             'brings its evidence along',
    'collapse': 'evidence of the whole cloud since it collapsed below one tile',
}


@dataclass(frozen=True)
class LockConfig:
    """
    CUSUM alarm and confirmation (nats; alarm 0: off), fraction re-spread on a lost lock.

    ``support``: where the confirming evidence is counted from (`SUPPORTS`).
    """

    alarm_nats: float
    respread_fraction: float
    confirm_nats: float
    support: str = 'place'

    def __post_init__(self):
        if self.alarm_nats < 0 or self.confirm_nats < 0:
            raise ConfigError(f'lock alarm_nats and confirm_nats must be >= 0, got '
                              f'{self.alarm_nats}, {self.confirm_nats}')
        check_registry(SUPPORTS, self.support, 'lock support')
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
        self.cusum = self.support = self.place_support = 0.0
        self.collapsed = False
        self.last_evidence = float('nan')
        self.place: np.ndarray | None = None      # (2,) the last reported position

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

    def place_evidence(self, xy, log_w, log_ratio, looks: float) -> float:
        """
        `evidence` over the particles ``xy (N, 2)`` within 1.5 tiles of the last reported place.

        Those are the reported cluster's cell and its 8 neighbours (`point_estimate`). NaN
        before the first update or when no particle is there.
        """
        if self.place is None:
            return float('nan')
        reach = 1.5 * self.converged_spread_m
        near = ((np.abs(xy[:, 0] - self.place[0]) <= reach)
                & (np.abs(xy[:, 1] - self.place[1]) <= reach))
        if not near.any():
            return float('nan')
        return self.evidence(np.asarray(log_w)[near], np.asarray(log_ratio)[near], looks)

    def observe(self, evidence: float, spread_m: float, place_evidence: float = float('nan'),
                place=None) -> bool:
        """
        One update: the evidence ``e_k`` and the particles' RMS spread after the update.

        ``place_evidence``: `place_evidence` before the update; ``place``: ``(2,)`` the
        position reported after it (None: unknown, the place support restarts). Returns True
        when the lock was just lost (the caller re-spreads the particles).
        """
        self.last_evidence = float(evidence)
        collapsed = self.collapsed = bool(spread_m < self.converged_spread_m)
        self._follow_place(place_evidence, place)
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
            self.place_support, self.place = 0.0, None
            self.n_lost += 1
            return True
        support = (max(self.support, self.place_support) if self.cfg.support == 'place'
                   else self.support)
        if self.state != 'tracking' and collapsed and support >= self.cfg.confirm_nats:
            self.state, self.cusum = 'tracking', 0.0
        return False

    def _follow_place(self, place_evidence: float, place) -> None:
        # the place persists while the reported position stays within a tile of the last one
        # (a car moves a few metres per update); a new place starts its sum from nothing
        if place is None:
            self.place_support, self.place = 0.0, None
            return
        place = np.asarray(place, dtype=np.float64)
        same = (self.place is not None
                and float(np.hypot(*(place - self.place))) <= self.converged_spread_m)
        if not same:
            self.place_support = 0.0
        elif np.isfinite(place_evidence):
            # a one-sided CUSUM in the place's favour: the evidence of its best recent run of
            # updates; early updates of a wide cloud hold few particles at the truth and would
            # otherwise count against a place that is right
            self.place_support = max(0.0, self.place_support + float(place_evidence))
        self.place = place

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
                     respread_fraction: float) -> tuple[bool, Estimate]:
    """
    One filter update under the lock monitor (the `Localizer`'s, and the tests' synthetic ones).

    ``log_likelihood`` ``(N,)`` weights the particles of ``pf`` (a `ParticleFilter`);
    ``log_ratio`` ``(N,)`` (`Calibration.log_ratio` of their similarities, or None: no
    monitoring) gives the evidence, taken over the prior weights before the update. A lost lock
    re-spreads ``respread_fraction`` of the particles. Returns whether the filter resampled and
    ``pf.estimate()`` of the cloud as it is now (computed once: the caller reports it).
    """
    evidence = place_e = float('nan')
    if log_ratio is not None:
        evidence = LockMonitor.evidence(pf.log_w, log_ratio, looks)
        if monitor.state != 'tracking':            # only a lock not yet confirmed needs it
            place_e = monitor.place_evidence(pf.xy, pf.log_w, log_ratio, looks)
    resampled = pf.update(log_likelihood)
    est = pf.estimate()
    if monitor.observe(evidence, est.spread_m, place_e, est.mean):
        pf.respread(respread_fraction)
        return True, pf.estimate()
    return resampled, est
