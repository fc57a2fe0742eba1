"""
Particle resampling schemes and weight bookkeeping on log-weights (pure functions).

Every sampler takes normalised or unnormalised **log**-weights ``(N,)`` and a
`numpy.random.Generator` and returns ``(M,)`` int64 ancestor indices. All are unbiased: the
expected number of copies of particle ``i`` is ``M * w_i``. Systematic resampling (one uniform
offset, ``M`` evenly spaced pointers) has the lowest variance and is what the filter uses;
stratified (one uniform per stratum) and multinomial (i.i.d. draws) are provided for comparison.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rewag_ros.base.errors import ShapeError, check_registry
from rewag_ros.localization.cloud_kernel import systematic_indices


def _check_log_weights(log_w) -> np.ndarray:
    log_w = np.asarray(log_w, dtype=np.float64)
    if log_w.ndim != 1 or log_w.shape[0] == 0:
        raise ShapeError(f'log-weights must have shape (N,) with N > 0, got {log_w.shape}')
    if np.isnan(log_w).any():
        raise ShapeError('log-weights contain NaN')
    return log_w


def _shifted_exp(log_w) -> tuple[np.ndarray, float, np.ndarray | None]:
    """Check log-weights ``(N,)``: them, their max, ``exp(log_w - max)`` (None: all -inf)."""
    log_w = _check_log_weights(log_w)
    top = np.max(log_w)
    return log_w, top, np.exp(log_w - top) if np.isfinite(top) else None


def _uniform(log_w: np.ndarray) -> np.ndarray:
    return np.full_like(log_w, -np.log(log_w.shape[0]))


def normalize_log_weights(log_w) -> np.ndarray:
    """
    Shift log-weights ``(N,)`` so that ``sum(exp(log_w)) == 1`` (``-inf`` stays ``-inf``).

    If every weight is ``-inf`` (no particle is plausible) the result is uniform.
    """
    log_w, top, e = _shifted_exp(log_w)
    return _uniform(log_w) if e is None else log_w - (top + np.log(np.sum(e)))


def normalize_with_ess(log_w) -> tuple[np.ndarray, float]:
    """
    `normalize_log_weights` of ``(N,)`` and its `effective_sample_size`, from one ``exp`` pass.

    The log-weights are exactly `normalize_log_weights`'; the ESS is that of the input, equal
    to the normalised weights' up to round-off.
    """
    log_w, top, e = _shifted_exp(log_w)
    if e is None:
        return _uniform(log_w), float(log_w.shape[0])
    total = np.sum(e)
    return log_w - (top + np.log(total)), float(total ** 2 / np.dot(e, e))


def weights_from_log(log_w) -> np.ndarray:
    """Normalised linear weights ``(N,)`` (sum 1) from log-weights ``(N,)``."""
    return np.exp(normalize_log_weights(log_w))


def log_mean_exp(log_l) -> float:
    """``log(mean(exp(log_l)))`` computed stably (``-inf`` if all entries are ``-inf``)."""
    _, top, e = _shifted_exp(log_l)
    return float('-inf') if e is None else float(top + np.log(np.mean(e)))


def effective_sample_size(log_w) -> float:
    """Kish's effective sample size ``1 / sum(w_i^2)`` of log-weights ``(N,)``; in ``[1, N]``."""
    log_w, _, e = _shifted_exp(log_w)
    if e is None:
        return float(log_w.shape[0])        # all -inf: uniform, as normalize_log_weights
    return float(np.sum(e) ** 2 / np.dot(e, e))   # one exp; (sum e)^2 / sum e^2: no division


def _cdf(w: np.ndarray) -> np.ndarray:
    cdf = np.cumsum(w)
    cdf[-1] = 1.0  # guard against round-off so every pointer < 1 finds an index
    return cdf


def _pointers_to_indices(w: np.ndarray, pointers: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(_cdf(w), pointers, side='right')
    return np.minimum(idx, w.shape[0] - 1).astype(np.int64)


def systematic(log_w, rng: np.random.Generator, m: int | None = None) -> np.ndarray:
    """Systematic resampling: pointers ``(u + k) / M``, ``u ~ U[0, 1)``; ``(M,)`` indices."""
    w = weights_from_log(log_w)
    m = w.shape[0] if m is None else int(m)
    # evenly spaced pointers: #{k : (u + k) / M < cdf_i} = ceil(M cdf_i - u), so the copies of
    # each particle follow from the CDF in O(N), without searching for every pointer
    return systematic_indices(w, m, rng.random())


def stratified(log_w, rng: np.random.Generator, m: int | None = None) -> np.ndarray:
    """Stratified resampling: pointers ``(u_k + k) / M``, ``u_k ~ U[0, 1)`` i.i.d.; ``(M,)``."""
    w = weights_from_log(log_w)
    m = w.shape[0] if m is None else int(m)
    pointers = (rng.random(m) + np.arange(m)) / m
    return _pointers_to_indices(w, pointers)


def multinomial(log_w, rng: np.random.Generator, m: int | None = None) -> np.ndarray:
    """Multinomial resampling: ``M`` i.i.d. draws from the weights; ``(M,)`` indices."""
    w = weights_from_log(log_w)
    m = w.shape[0] if m is None else int(m)
    return _pointers_to_indices(w, np.sort(rng.random(m)))


RESAMPLERS: dict[str, Callable[..., np.ndarray]] = {
    'systematic': systematic,
    'stratified': stratified,
    'multinomial': multinomial,
}


def resample(name: str, log_w, rng: np.random.Generator, m: int | None = None) -> np.ndarray:
    """Look up resampler ``name`` in `RESAMPLERS` and return its ``(M,)`` ancestor indices."""
    return check_registry(RESAMPLERS, name, 'resampler')(log_w, rng, m)
