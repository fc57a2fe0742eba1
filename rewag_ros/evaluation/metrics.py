"""
Localization metrics of a filter run against ground truth (the paper's error/spread/steps).

Per update ``k`` the filter reports an estimate ``(K, 2)`` and an RMS particle spread ``(K,)``;
ground truth gives the true positions ``(K, 2)``. Conventions:

* ``error_m[k]`` = Euclidean distance between estimate and truth after update ``k``;
* ``converged_step`` = the first update (1-based count of updates, as in the paper's
  "converged after N updates") whose reported spread is below the threshold (the tile size), or
  ``None``. It says the filter *claimed* a lock, right or wrong;
* ``localized_step`` = the first update from which the error stays below the threshold to the
  end of the run (``None`` if the final error is not below it); ``localized`` = it exists;
* ``wrong_lock`` = at some update the spread was below the threshold while the error was not (a
  confident wrong pose); ``wrong_lock_updates`` counts those updates;
* ``final_error_m`` / ``final_std_m`` = error / spread after the last update;
* ``mean_error_m`` = mean error over all updates; ``mean_error_after_convergence_m`` over the
  updates from the converged step on (``None`` if never converged).

The spread is the one the filter reports (`Estimate.spread_m`: the lock monitor inflates it on a
contradicted lock), so a wrong lock the filter itself flags is not counted as converged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rewag_ros.base.errors import ShapeError


def position_errors(estimates, truth) -> np.ndarray:
    """Estimates ``(K, 2)`` and truth ``(K, 2)`` -> Euclidean errors ``(K,)`` in metres."""
    est = np.asarray(estimates, dtype=float)
    tru = np.asarray(truth, dtype=float)
    if est.ndim != 2 or est.shape[1] != 2 or est.shape != tru.shape:
        raise ShapeError(f'estimates and truth must both be (K, 2), got {est.shape}, {tru.shape}')
    return np.hypot(*(est - tru).T)


def convergence_step(spread_m, threshold_m: float) -> int | None:
    """First 1-based update index with ``spread < threshold_m``, or ``None`` if never."""
    spread = np.asarray(spread_m, dtype=float)
    if spread.ndim != 1:
        raise ShapeError(f'spread must be (K,), got {spread.shape}')
    hits = np.flatnonzero(spread < threshold_m)
    return int(hits[0]) + 1 if hits.size else None


def localized_step(errors_m, threshold_m: float) -> int | None:
    """First 1-based update from which every error is below ``threshold_m``, or ``None``."""
    err = np.asarray(errors_m, dtype=float)
    if err.ndim != 1:
        raise ShapeError(f'errors must be (K,), got {err.shape}')
    if not err.size or not err[-1] < threshold_m:
        return None
    off = np.flatnonzero(~(err < threshold_m))
    return int(off[-1]) + 2 if off.size else 1


@dataclass(frozen=True)
class RunMetrics:
    """Summary of one localization run (see module docstring for the definitions)."""

    steps: int
    final_error_m: float
    mean_error_m: float
    final_std_m: float
    converged_step: int | None
    mean_error_after_convergence_m: float | None
    localized: bool
    localized_step: int | None
    wrong_lock: bool
    wrong_lock_updates: int
    error_m: list[float]
    std_m: list[float]

    def to_dict(self) -> dict:
        """JSON-safe dict (per-step arrays as lists)."""
        return {'steps': self.steps, 'final_error_m': self.final_error_m,
                'mean_error_m': self.mean_error_m, 'final_std_m': self.final_std_m,
                'converged_step': self.converged_step,
                'mean_error_after_convergence_m': self.mean_error_after_convergence_m,
                'localized': self.localized, 'localized_step': self.localized_step,
                'wrong_lock': self.wrong_lock, 'wrong_lock_updates': self.wrong_lock_updates,
                'error_m': self.error_m, 'std_m': self.std_m}


def run_metrics(estimates, truth, spread_m, threshold_m: float) -> RunMetrics:
    """Estimates ``(K, 2)``, truth ``(K, 2)``, spreads ``(K,)`` -> `RunMetrics` (K >= 1)."""
    err = position_errors(estimates, truth)
    spread = np.asarray(spread_m, dtype=float)
    if spread.shape != err.shape:
        raise ShapeError(f'spread must be ({err.shape[0]},), got {spread.shape}')
    if err.shape[0] == 0:
        raise ShapeError('a run needs at least one update to be scored')
    conv = convergence_step(spread, threshold_m)
    after = None if conv is None else float(np.mean(err[conv - 1:]))
    loc_step = localized_step(err, threshold_m)
    wrong = (spread < threshold_m) & ~(err < threshold_m)
    return RunMetrics(steps=int(err.shape[0]), final_error_m=float(err[-1]),
                      mean_error_m=float(np.mean(err)), final_std_m=float(spread[-1]),
                      converged_step=conv, mean_error_after_convergence_m=after,
                      localized=loc_step is not None, localized_step=loc_step,
                      wrong_lock=bool(wrong.any()), wrong_lock_updates=int(wrong.sum()),
                      error_m=[float(v) for v in err], std_m=[float(v) for v in spread])


def summarize_timings(seconds) -> dict:
    """Update durations ``(K,)`` in seconds -> median / mean / p90 / max in milliseconds."""
    t = np.asarray(seconds, dtype=float) * 1e3
    if t.size == 0:
        return {'median_ms': None, 'mean_ms': None, 'p90_ms': None, 'max_ms': None}
    return {'median_ms': float(np.median(t)), 'mean_ms': float(np.mean(t)),
            'p90_ms': float(np.percentile(t, 90)), 'max_ms': float(np.max(t))}
