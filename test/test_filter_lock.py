"""Lock monitoring on a synthetic similarity field: contradicted locks widen, kidnaps recover."""

import itertools

import numpy as np
import pytest

from rewag_ros.base.errors import ConfigError, RegistryError
from rewag_ros.localization import calibration as C
from rewag_ros.localization.lock import LockConfig, LockMonitor, monitored_update
from rewag_ros.localization.measurement import GaussianMeasurementModel
from rewag_ros.localization.motion import MotionModel
from rewag_ros.localization.particle_filter import ParticleFilter

BOUNDS = (0.0, 0.0, 1500.0, 1500.0)
CAL = C.Calibration(sigma=0.2, looks_per_update=0.5, true_mean=0.8, true_std=0.1,
                    near_mean=0.5, near_std=0.15, far_mean=0.2, far_std=0.15)


def _sim(xy, truth, rng):
    """Return a network-like view: 0.8 at the truth, 0.2 one tile (60 m) away, + noise."""
    d = np.hypot(*(xy - truth).T)
    return 0.8 - 0.6 * np.minimum(d / 60.0, 1.0) + rng.normal(0.0, 0.05, len(d))


def _setup(n=4000, seed=0):
    pf = ParticleFilter(BOUNDS, n, motion=MotionModel(0.02, 0.01), resample_threshold=0.1,
                        resampler='systematic', alpha_slow=0.0, alpha_fast=0.0, roughening_m=0.0,
                        converged_spread_m=60.0, init_sampler='random', seed=seed)
    mon = LockMonitor(LockConfig(alarm_nats=6.0, respread_fraction=0.9, confirm_nats=2.0), 60.0)
    return pf, mon, GaussianMeasurementModel(CAL.effective_sigma, 0.0)


def _step(pf, mon, meas, truth, rng, step=(10.0, 0.0)):
    pf.predict(np.asarray(step), float(np.hypot(*step)), 0.0)
    s = _sim(pf.xy, truth, rng)
    monitored_update(pf, mon, meas.log_likelihood(s), CAL.log_ratio(s), CAL.looks_per_update, 0.9)
    return mon.apply(pf.estimate())


def test_kidnapped_filter_detects_the_lost_lock_and_relocalizes():
    rng = np.random.default_rng(3)
    pf, mon, meas = _setup()
    truth = np.array([200.0, 300.0])
    states, errors = [], []
    for k in range(110):                            # the truth stays inside the map
        truth = truth + (10.0, 0.0)
        if k == 40:
            truth = truth + (0.0, 1000.0)           # teleported 1 km north mid-drive
        est = _step(pf, mon, meas, truth, rng)
        states.append(est.state)
        errors.append(float(np.hypot(*(est.mean - truth))))
    assert states[0] == 'global_search'
    assert states[39] == 'tracking' and errors[39] < 20.0      # locked before the kidnap
    after = states[40:]
    assert 'lost' in after                                       # the monitor noticed
    first_lost = 40 + after.index('lost')
    assert first_lost < 40 + 15
    back = [k for k in range(first_lost, 110) if states[k] == 'tracking' and errors[k] < 60]
    assert back and back[0] < 40 + 60                           # re-localized within 60 updates
    assert all(e < 60.0 for e in errors[back[0]:])
    assert mon.n_lost >= 1 and pf.n_respread > 0


def test_covariance_of_a_contradicted_lock_grows_and_it_is_not_converged():
    rng = np.random.default_rng(4)
    pf, mon, meas = _setup(n=2000)
    truth = np.array([700.0, 700.0])
    pf.initialize_pose(truth, std_m=5.0)
    est = _step(pf, mon, meas, truth, rng, step=(0.0, 0.0))
    assert est.state == 'global_search' and not est.converged    # collapsed, not yet confirmed
    assert est.spread_m > 60.0
    for _ in range(3):
        est = _step(pf, mon, meas, truth, rng, step=(0.0, 0.0))
    assert est.state == 'tracking' and est.converged and est.spread_m < 20.0
    elsewhere = truth + (0.0, 600.0)                # the camera now sees another place
    traces, converged = [], []
    while mon.state == 'tracking':
        est = _step(pf, mon, meas, elsewhere, rng, step=(0.0, 0.0))
        if mon.state != 'tracking':
            break
        traces.append(float(np.trace(est.cov)))
        converged.append(est.converged)
    assert len(traces) >= 2
    assert all(b > a for a, b in itertools.pairwise(traces))    # wider at every update
    assert traces[-1] > 10 * 60.0 ** 2 / 4                       # far wider than a tile
    assert not converged[-1]
    assert mon.state == 'lost' and est.spread_m > 300.0         # re-spread over the map


def test_a_right_lock_stays_tracking_and_tight():
    rng = np.random.default_rng(5)
    pf, mon, meas = _setup(n=2000)
    truth = np.array([300.0, 300.0])
    pf.initialize_pose(truth, std_m=5.0)
    for k in range(80):
        truth = truth + (10.0, 0.0)
        est = _step(pf, mon, meas, truth, rng)
        assert k < 3 or (est.state == 'tracking' and est.converged)   # confirmed, then kept
    assert mon.n_lost == 0 and est.spread_m < 30.0


def test_evidence_and_config_checks():
    lw = np.array([np.log(0.5), np.log(0.5), -np.inf])
    assert LockMonitor.evidence(lw, np.array([2.0, 4.0, -4.0]), 0.5) == pytest.approx(1.5)
    assert LockMonitor.evidence(lw, np.full(3, np.nan), 1.0) == 0.0
    with pytest.raises(ConfigError):
        LockConfig(alarm_nats=-1.0, respread_fraction=0.5, confirm_nats=2.0)
    with pytest.raises(ConfigError):
        LockConfig(alarm_nats=6.0, respread_fraction=0.0, confirm_nats=2.0)
    off = LockMonitor(LockConfig(0.0, 0.9, 2.0), 60.0)
    off.observe(0.0, 10.0)
    assert off.state == 'tracking' and not off.observe(-100.0, 10.0) and off.inflation_var == 0


def _monitor(support):
    return LockMonitor(LockConfig(6.0, 0.9, 2.0, support), 60.0)


def test_place_support_confirms_at_the_collapse_what_the_search_already_found():
    place, updates = np.array([500.0, 500.0]), {}
    for support in ('place', 'collapse'):
        mon = _monitor(support)
        for k in range(30):
            wide = k < 10                        # the search found the place, cloud still wide
            mon.observe(0.1 if wide else 0.5, 400.0 if wide else 30.0, 0.5,
                        place + (3.0 * k, 0.0))
            if mon.state == 'tracking':
                updates[support] = k
                break
    assert updates == {'place': 10, 'collapse': 13}   # 10 x 0.5 nats before; 4 x 0.5 after


def test_place_support_restarts_when_the_place_moves_or_is_contradicted():
    mon = _monitor('place')
    for k in range(10):                          # the heaviest cluster jumps a tile each update
        mon.observe(0.1, 400.0, 0.5, np.array([100.0 + 70.0 * k, 0.0]))
    assert mon.place_support == 0.0
    mon.observe(0.5, 30.0, 0.5, np.array([800.0, 0.0]))
    assert mon.state == 'global_search'          # collapsed, not yet confirmed
    wrong = _monitor('place')
    for _ in range(10):                          # a place that sees what a wrong place sees
        wrong.observe(-0.1, 400.0, -0.5, np.array([0.0, 0.0]))
    for _ in range(12):
        if wrong.observe(-0.5, 30.0, -0.5, np.array([0.0, 0.0])):
            break
    assert wrong.state == 'lost' and wrong.place_support == 0.0 and wrong.place is None
    with pytest.raises(RegistryError):
        LockConfig(6.0, 0.9, 2.0, 'nowhere')


def test_place_support_changes_the_state_only_never_the_particles():
    runs = {}
    for support in ('place', 'collapse'):
        rng = np.random.default_rng(6)
        pf, _, _ = _setup(n=3000, seed=2)
        # a weak network (twice the sigma): the cloud stays wide long after its heaviest
        # cluster reached the truth
        meas = GaussianMeasurementModel(2.0 * CAL.effective_sigma, 0.0)
        mon = _monitor(support)
        truth, states, means = np.array([300.0, 400.0]), [], []
        for _ in range(50):
            truth = truth + (10.0, 0.0)
            est = _step(pf, mon, meas, truth, rng)
            states.append(est.state)
            means.append(est.mean)
        runs[support] = states.index('tracking'), np.array(means)
    assert runs['place'][0] < runs['collapse'][0]
    np.testing.assert_array_equal(runs['place'][1], runs['collapse'][1])
