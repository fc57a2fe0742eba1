"""Particle filter on synthetic likelihoods with known truth (no network)."""

import numpy as np
import pytest

from rewag_ros.base.errors import ConfigError, GeometryError, RegistryError, ShapeError
from rewag_ros.localization import resampling
from rewag_ros.localization.measurement import GaussianMeasurementModel
from rewag_ros.localization.motion import MotionModel
from rewag_ros.localization.particle_filter import ParticleFilter

BOUNDS = (0.0, 0.0, 3000.0, 3000.0)


def make_filter(bounds, n, **changes) -> ParticleFilter:
    """Build a filter with the settings these tests were written for (0.5 resampling)."""
    kw = {'motion': MotionModel(0.02, 0.01), 'resample_threshold': 0.5,
          'resampler': 'systematic', 'alpha_slow': 0.0, 'alpha_fast': 0.0, 'roughening_m': 0.0,
          'converged_spread_m': 60.0, 'init_sampler': 'random', 'seed': 0}
    return ParticleFilter(bounds, n, **{**kw, **changes})


def _gauss_loglik(xy, truth, sigma=40.0):
    return -np.sum((xy - truth) ** 2, axis=1) / (2 * sigma ** 2)


def _drive(n_steps, start=(700.0, 800.0), step=(12.0, 5.0)):
    return np.asarray(start) + np.arange(n_steps)[:, None] * np.asarray(step)


def test_converges_from_uniform_on_synthetic_likelihood():
    pf = make_filter(BOUNDS, 5000, seed=3, converged_spread_m=60.0)
    truth = _drive(25)
    rng = np.random.default_rng(0)
    spreads = []
    for k in range(len(truth)):
        if k:
            d = truth[k] - truth[k - 1]
            pf.predict(d, float(np.hypot(*d)), 0.0)
        noisy = truth[k] + rng.normal(0, 10, 2)  # the "sensor" is itself noisy
        pf.update(_gauss_loglik(pf.xy, noisy))
        spreads.append(pf.estimate().spread_m)
    est = pf.estimate()
    assert np.hypot(*(est.mean - truth[-1])) < 15.0
    assert est.converged and est.spread_m < 60.0
    assert spreads[0] > spreads[-1]
    assert pf.n_resamples > 0
    assert 1 <= est.ess <= 5000


def test_multimodal_likelihood_resolved_by_motion():
    # Two identical-looking places 1 km apart: one update is ambiguous; the look-alike only
    # exists at the first location, so moving on resolves it.
    pf = make_filter(BOUNDS, 8000, seed=4)
    truth = _drive(12, start=(500.0, 1500.0), step=(15.0, 0.0))
    ghost_offset = np.array([1000.0, 0.0])
    for k in range(len(truth)):
        if k:
            d = truth[k] - truth[k - 1]
            pf.predict(d, float(np.hypot(*d)), 0.0)
        ll = _gauss_loglik(pf.xy, truth[k])
        if k == 0:
            ll = np.logaddexp(ll, _gauss_loglik(pf.xy, truth[k] + ghost_offset))
        pf.update(ll)
        if k == 0:  # both modes hold a good share of the mass
            near_ghost = np.hypot(*(pf.xy - truth[0] - ghost_offset).T) < 150
            near_truth = np.hypot(*(pf.xy - truth[0]).T) < 150
            assert pf.weights()[near_ghost].sum() > 0.25
            assert pf.weights()[near_truth].sum() > 0.25
    assert np.hypot(*(pf.estimate().mean - truth[-1])) < 20.0


def test_outside_bounds_gets_zero_weight_and_lost_filter_reinitialises():
    pf = make_filter((0, 0, 100, 100), 1000, seed=0, resample_threshold=0.0)
    pf.initialize_gaussian([100.0, 50.0], np.eye(2) * 20.0 ** 2)
    outside = ~pf.inside()
    assert 0.3 < outside.mean() < 0.7
    pf.update(np.zeros(1000))
    assert np.all(pf.weights()[outside] == 0)
    np.testing.assert_allclose(pf.weights()[~outside].sum(), 1.0)
    pf.initialize_gaussian([500.0, 500.0], np.eye(2))
    pf.update(np.zeros(1000))
    assert pf.n_all_outside == 1 and pf.inside().all()


def test_gaussian_init_statistics_and_estimate():
    pf = make_filter(BOUNDS, 30000, seed=1, estimate='mean')   # the sample statistics
    cov = np.array([[900.0 ** 2, 2e5], [2e5, 400.0 ** 2]])
    pf.initialize_gaussian([1500.0, 1200.0], cov, yaw=0.5)
    est = pf.estimate()
    np.testing.assert_allclose(est.mean, [1500, 1200], atol=15)
    np.testing.assert_allclose(est.cov, cov, rtol=0.05, atol=5e3)
    assert est.spread_m == pytest.approx(np.sqrt(np.trace(cov)), rel=0.02)
    assert est.yaw == pytest.approx(0.5, abs=1e-5) and not est.converged
    assert est.n_particles == 30000 and est.ess == pytest.approx(30000)
    pf.initialize_pose([10.0, 20.0], yaw=-1.0)
    assert np.all(pf.xy == [10.0, 20.0]) and pf.estimate().converged


def test_support_restricts_init_and_injection_and_falls_back_counted():
    def band(xy):   # the robot can only be where 900 <= y < 1100
        return (xy[:, 1] >= 900.0) & (xy[:, 1] < 1100.0)
    pf = make_filter(BOUNDS, 20000, seed=3, support=band)
    assert band(pf.xy).all() and pf.init_shortfall == 0        # uniform init in the band
    assert pf.xy[:, 0].min() < 100 and pf.xy[:, 0].max() > BOUNDS[2] - 100
    pf.initialize_gaussian([1500.0, 1000.0], np.eye(2) * 300.0 ** 2)
    assert band(pf.xy).all()
    # the truncated Gaussian: x keeps its std, y is the N(1000, 300) cut to +-100 m (std 56.3)
    assert pf.xy[:, 0].std() == pytest.approx(300.0, rel=0.03)
    assert pf.xy[:, 1].std() == pytest.approx(56.3, rel=0.03)
    assert pf.xy[:, 1].mean() == pytest.approx(1000.0, abs=2.0)
    assert np.all(pf.log_w == pf.log_w[0])                     # equal weights: no reweighting
    pf.initialize_gaussian([1500.0, 2500.0], np.eye(2))          # 1500 m off the band
    assert pf.init_shortfall == 20000                          # nothing could be placed ...
    assert pf.xy[:, 1].mean() == pytest.approx(2500.0, abs=1.0)  # ... so the prior is kept
    pf.initialize_pose([10.0, 20.0], yaw=0.0)                   # an explicit pose is trusted
    assert np.all(pf.xy == [10.0, 20.0])
    inj = make_filter(BOUNDS, 4000, seed=4, support=band, alpha_slow=0.05, alpha_fast=0.5)
    inj.initialize_pose([1500.0, 1000.0])
    for k in range(6):   # a likelihood collapse after 3 updates triggers injection
        inj.update(np.full(4000, 0.0 if k < 3 else -20.0))
    assert inj.n_injected > 0
    moved = ~np.all(inj.xy == [1500.0, 1000.0], axis=1)
    assert moved.sum() > 1000 and band(inj.xy[moved]).all()   # injected only inside the band


def test_sobol_start_same_distribution_with_fewer_holes():
    from scipy.spatial import cKDTree

    def band(xy):
        return (xy[:, 1] >= 900.0) & (xy[:, 1] < 1100.0)
    query = np.random.default_rng(0).uniform([1000.0, 900.0], [2000.0, 1100.0], (4000, 2))
    gap = {}
    for sampler in ('random', 'sobol'):
        pf = make_filter(BOUNDS, 20000, seed=3, support=band, init_sampler=sampler)
        assert band(pf.xy).all() and pf.init_shortfall == 0
        pf.initialize_gaussian([1500.0, 1000.0], np.eye(2) * 300.0 ** 2)
        assert band(pf.xy).all() and np.all(pf.log_w == pf.log_w[0])
        # the same truncated Gaussian as the i.i.d. draw (see the support test)
        assert pf.xy[:, 0].std() == pytest.approx(300.0, rel=0.03)
        assert pf.xy[:, 1].std() == pytest.approx(56.3, rel=0.03)
        assert pf.xy[:, 0].mean() == pytest.approx(1500.0, abs=5.0)
        gap[sampler] = cKDTree(pf.xy).query(query)[0]   # distance to the nearest particle
    # measured: mean 1.80 -> 1.52 m, 99th percentile 4.99 -> 3.67 m
    assert gap['sobol'].mean() < 0.9 * gap['random'].mean()
    assert np.percentile(gap['sobol'], 99) < 0.85 * np.percentile(gap['random'], 99)
    a, b, c = (make_filter(BOUNDS, 500, seed=s, init_sampler='sobol').xy for s in (5, 5, 6))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    with pytest.raises(ConfigError, match="valid: \\['random', 'sobol'\\]"):
        make_filter(BOUNDS, 10, init_sampler='halton')


def test_same_seed_same_particles():
    def run(seed):
        pf = make_filter(BOUNDS, 2000, seed=seed)
        for k in range(5):
            pf.predict(np.array([10.0, 0.0]), 10.0, 0.1)
            pf.update(_gauss_loglik(pf.xy, [1000.0 + 10 * k, 1000.0], 200.0))
        return pf.xy.copy(), pf.log_w.copy()
    a, b, c = run(7), run(7), run(8)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c[0])


def test_injection_recovers_from_kidnapping():
    """Converge at A, teleport the truth to B: only the AMCL-style injection recovers."""
    def run(alpha_slow, alpha_fast):
        pf = make_filter(BOUNDS, 4000, seed=5, alpha_slow=alpha_slow, alpha_fast=alpha_fast,
                         motion=MotionModel(0.05, 0.0))
        meas = GaussianMeasurementModel(sigma=0.1, outlier_weight=0.0)
        a, b = np.array([600.0, 600.0]), np.array([2300.0, 2200.0])
        for k in range(40):
            truth = a if k < 10 else b
            pf.predict(np.zeros(2), 5.0, 0.0)
            # similarity 1 near the truth, decaying to 0.3 far away (like a matcher)
            sim = 0.3 + 0.7 * np.exp(-np.sum((pf.xy - truth) ** 2, 1) / (2 * 60.0 ** 2))
            pf.update(meas.log_likelihood(sim))
        return np.hypot(*(pf.estimate().mean - b)), pf.n_injected
    err_plain, inj_plain = run(0.0, 0.0)
    err_aug, inj_aug = run(0.05, 0.5)
    assert inj_plain == 0 and inj_aug > 0
    assert err_aug < 30.0 < err_plain


def test_bad_arguments():
    with pytest.raises(ConfigError):
        make_filter(BOUNDS, 0)
    with pytest.raises(ConfigError):
        make_filter(BOUNDS, 10, alpha_slow=0.1, alpha_fast=0.05)
    with pytest.raises(GeometryError):
        make_filter((0, 0, -1, 5), 10)
    pf = make_filter(BOUNDS, 10)
    with pytest.raises(ShapeError):
        pf.update(np.zeros(9))
    with pytest.raises(GeometryError):
        pf.initialize_gaussian([0.0, 0.0], -np.eye(2))


def test_measurement_model_formula():
    m = GaussianMeasurementModel(sigma=0.2, outlier_weight=0.0)
    ll = m.log_likelihood(np.array([1.0, 0.8, 0.0, np.nan]), valid=[True, True, False, True])
    assert ll[0] == 0.0
    assert ll[1] == pytest.approx(-(0.2 ** 2) / (2 * 0.04))
    assert ll[2] == -np.inf and ll[3] == -np.inf
    with pytest.raises(ConfigError):
        GaussianMeasurementModel(sigma=0.0, outlier_weight=0.0)


def test_measurement_outlier_mixture_bounds_the_cost_of_a_bad_frame():
    s = np.array([1.0, 0.8, 0.0, -1.0, np.nan])
    plain = GaussianMeasurementModel(sigma=0.2, outlier_weight=0.0).log_likelihood(s)
    mixed = GaussianMeasurementModel(sigma=0.2, outlier_weight=0.05).log_likelihood(s)
    np.testing.assert_allclose(np.exp(mixed[:4]), 0.95 * np.exp(plain[:4]) + 0.05, rtol=1e-12)
    assert mixed[3] == pytest.approx(np.log(0.05 + 0.95 * np.exp(-50.0)))   # floor ~ log z
    assert mixed[4] == -np.inf
    for bad in (-0.1, 1.0):
        with pytest.raises(ConfigError, match='outlier_weight'):
            GaussianMeasurementModel(sigma=0.2, outlier_weight=bad)


def test_roughening_spreads_resampled_duplicates_by_its_std():
    pf = make_filter((-1e4, -1e4, 1e4, 1e4), 20000, roughening_m=3.0, seed=4)
    pf.initialize_pose([100.0, -50.0])            # every particle on one point
    pf.resample()
    np.testing.assert_allclose(pf.xy.mean(0), [100.0, -50.0], atol=0.1)
    np.testing.assert_allclose(pf.xy.std(0), [3.0, 3.0], rtol=0.03)
    plain = make_filter((-1e4, -1e4, 1e4, 1e4), 100, seed=4)
    plain.initialize_pose([100.0, -50.0])
    plain.resample()
    assert np.all(plain.xy == [100.0, -50.0])     # off by default: duplicates stay put
    with pytest.raises(ConfigError, match='roughening_m'):
        make_filter((0, 0, 1, 1), 10, roughening_m=-1.0)


def test_cluster_estimate_reports_the_heaviest_mode_with_the_whole_clouds_covariance():
    rng = np.random.default_rng(0)
    pfs = {m: make_filter(BOUNDS, 1000, estimate=m) for m in ('mean', 'cluster')}
    xy = np.concatenate([rng.normal((500.0, 500.0), 5.0, (700, 2)),
                         rng.normal((2500.0, 2000.0), 5.0, (300, 2))])
    yaw = np.concatenate([np.full(700, 0.3), np.full(300, -2.0)])
    for pf in pfs.values():
        pf.xy, pf.yaw = xy.copy(), yaw.copy()
        pf.log_w = np.full(1000, -np.log(1000.0))
    mean, cluster = (pfs[m].estimate() for m in ('mean', 'cluster'))
    # the plain mean lies between the modes, over a km from every particle
    assert np.linalg.norm(mean.mean - (1100.0, 950.0)) < 20.0
    assert np.linalg.norm(cluster.mean - (500.0, 500.0)) < 2.0
    assert abs(cluster.yaw - 0.3) < 1e-3
    # the spread is the whole cloud's, about the reported point: never tight on two modes
    assert cluster.spread_m >= mean.spread_m > 900.0 and not cluster.converged
    # and so is the heading variance: 30 % of the cloud points 2.3 rad away from the reported yaw
    assert cluster.yaw_var == pytest.approx(0.3 * 2.3 ** 2, rel=1e-3)
    one_mode = make_filter(BOUNDS, 1000, estimate='cluster')
    one_mode.xy, one_mode.yaw = xy[:700].copy(), yaw[:700].copy()
    one_mode.log_w = np.full(700, -np.log(700.0))
    one_mode.n = 700
    assert one_mode.estimate().converged
    with pytest.raises(RegistryError, match='valid choices: cluster, mean'):
        make_filter(BOUNDS, 10, estimate='mode')


def test_estimate_moments_match_their_definitions():
    """Mean, covariance about it, circular heading and its variance, against plain formulas."""
    pf = make_filter(BOUNDS, 3000, seed=5, converged_spread_m=60.0, estimate='mean')
    rng = np.random.default_rng(5)
    pf.xy = rng.normal(400.0, [30.0, 80.0], (3000, 2))
    pf.yaw = np.pi + rng.normal(0.0, 0.4, 3000)           # straddles the +-pi wrap
    pf.log_w = resampling.normalize_log_weights(rng.normal(0.0, 1.0, 3000))
    est = pf.estimate()
    w = np.exp(pf.log_w)
    mean = w @ pf.xy
    d = pf.xy - mean
    np.testing.assert_allclose(est.mean, mean, rtol=1e-12)
    np.testing.assert_allclose(est.cov, (d * w[:, None]).T @ d, rtol=1e-9)
    yaw = np.arctan2(w @ np.sin(pf.yaw), w @ np.cos(pf.yaw))
    assert abs(np.angle(np.exp(1j * (est.yaw - yaw)))) < 1e-5
    dev = np.angle(np.exp(1j * (pf.yaw - yaw)))
    assert est.yaw_var == pytest.approx(w @ dev ** 2, rel=1e-4)
