"""Resampler properties: unbiased copy counts, systematic variance bound, ESS, determinism."""

import numpy as np
import pytest

from rewag_ros.base.errors import RegistryError, ShapeError
from rewag_ros.localization import resampling

WEIGHTS = np.array([0.05, 0.4, 0.15, 0.3, 0.1, 0.0])
with np.errstate(divide='ignore'):
    LOG_WEIGHTS = np.log(WEIGHTS)  # the last one is -inf


def _counts(idx, n):
    return np.bincount(idx, minlength=n)


@pytest.mark.parametrize('name', sorted(resampling.RESAMPLERS))
def test_resamplers_are_unbiased(name):
    rng = np.random.default_rng(1)
    log_w = LOG_WEIGHTS
    n = WEIGHTS.size
    total = np.zeros(n)
    reps = 3000
    for _ in range(reps):
        total += _counts(resampling.resample(name, log_w, rng), n)
    mean = total / reps
    # Expected copies n * w_i; multinomial std per rep <= sqrt(n w (1-w)) ~ 1.2.
    np.testing.assert_allclose(mean, n * WEIGHTS, atol=0.08)
    assert total[-1] == 0  # zero-weight particle is never drawn


def test_systematic_counts_are_floor_or_ceil():
    rng = np.random.default_rng(2)
    w = rng.dirichlet(np.ones(50))
    for _ in range(200):
        c = _counts(resampling.systematic(np.log(w), rng), 50)
        assert np.all(c >= np.floor(50 * w) - 1e-9)
        assert np.all(c <= np.ceil(50 * w) + 1e-9)
        assert c.sum() == 50


def test_output_size_and_unnormalised_input():
    rng = np.random.default_rng(3)
    log_w = np.log(WEIGHTS + 1e-3) + 1234.5  # shift must not matter
    idx = resampling.systematic(log_w, rng, m=1000)
    assert idx.shape == (1000,) and idx.dtype == np.int64
    frac = _counts(idx, WEIGHTS.size) / 1000
    np.testing.assert_allclose(frac, (WEIGHTS + 1e-3) / (WEIGHTS + 1e-3).sum(), atol=2e-3)


def test_effective_sample_size():
    assert resampling.effective_sample_size(np.zeros(100)) == pytest.approx(100)
    one_hot = np.full(100, -np.inf)
    one_hot[7] = 0.0
    assert resampling.effective_sample_size(one_hot) == pytest.approx(1.0)
    two = np.full(100, -np.inf)
    two[[3, 9]] = 5.0
    assert resampling.effective_sample_size(two) == pytest.approx(2.0)
    w = np.array([0.5, 0.25, 0.25])
    assert resampling.effective_sample_size(np.log(w) - 40) == pytest.approx(1 / (w ** 2).sum())


def test_normalize_with_ess_is_both_in_one_pass():
    g = np.random.default_rng(4)
    for log_w in (g.normal(3.0, 8.0, 5000), np.r_[np.full(50, -np.inf), g.normal(0, 1, 50)],
                  np.full(6, -np.inf)):
        norm, ess = resampling.normalize_with_ess(log_w)
        assert np.array_equal(norm, resampling.normalize_log_weights(log_w))
        assert ess == pytest.approx(resampling.effective_sample_size(norm), rel=1e-12)
    with pytest.raises(ShapeError, match='NaN'):
        resampling.normalize_with_ess(np.array([0.0, np.nan]))


def test_normalize_all_minus_inf_is_uniform():
    out = resampling.weights_from_log(np.full(4, -np.inf))
    np.testing.assert_allclose(out, 0.25)


def test_determinism_and_errors():
    a = resampling.systematic(LOG_WEIGHTS, np.random.default_rng(9))
    b = resampling.systematic(LOG_WEIGHTS, np.random.default_rng(9))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ShapeError):
        resampling.systematic(np.zeros((2, 2)), np.random.default_rng(0))
    with pytest.raises(ShapeError):
        resampling.systematic(np.array([0.0, np.nan]), np.random.default_rng(0))
    with pytest.raises(RegistryError, match='systematic'):
        resampling.resample('bogus', np.zeros(3), np.random.default_rng(0))


def test_systematic_equals_the_search_over_its_pointers():
    """The O(N) copy counts give the indices of searching each pointer (u + k) / M in the CDF."""
    for seed in range(300):
        g = np.random.default_rng(seed)
        n = int(g.integers(1, 2000))
        m = n if seed % 2 else int(g.integers(1, 2000))
        log_w = g.normal(0.0, [0.0, 0.1, 3.0, 30.0][seed % 4], n)
        if seed % 5 == 0:
            log_w[g.random(n) < 0.5] = -np.inf
        if not np.isfinite(log_w).any():
            log_w[0] = 0.0
        w = resampling.weights_from_log(log_w)
        u = np.random.default_rng(seed).random()
        cdf = np.cumsum(w)
        cdf[-1] = 1.0
        ref = np.minimum(np.searchsorted(cdf, (u + np.arange(m)) / m, side='right'), n - 1)
        got = resampling.systematic(log_w, np.random.default_rng(seed), m)
        assert got.dtype == np.int64 and np.array_equal(got, ref), seed
        assert np.all(w[got] > 0)                         # never a particle of zero weight
