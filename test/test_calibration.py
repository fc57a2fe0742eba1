"""Measurement calibration: sigma and tempering recovered from synthetic data, YAML, lookup."""

import numpy as np
import pytest

from rewag_ros.base.errors import ConfigError, DataError
from rewag_ros.localization import calibration as C


def _synthetic(sigma, n=20000, seed=0):
    """Similarities whose distance from 1 is |N(0, sigma)|: the model's own assumption."""
    rng = np.random.default_rng(seed)
    true = 1.0 - np.abs(rng.normal(0.0, sigma, n))
    near = rng.normal(0.45, 0.15, n)
    far = rng.normal(0.15, 0.2, n)
    return true, near, far


@pytest.mark.parametrize('sigma', [0.1, 0.25, 0.4])
def test_fit_recovers_sigma_of_synthetic_similarities(sigma):
    true, near, far = _synthetic(sigma)
    cal = C.fit(true, near, far)
    assert cal.sigma == pytest.approx(sigma, rel=0.02)
    assert cal.looks_per_update == 1.0 and cal.effective_sigma == pytest.approx(cal.sigma)
    assert cal.far_mean == pytest.approx(0.15, abs=0.01)
    assert cal.far_std == pytest.approx(0.2, rel=0.05)
    assert cal.near_mean == pytest.approx(0.45, abs=0.01)


def _ar1(phi, n, rng):
    x = np.zeros(n)
    for k in range(1, n):
        x[k] = phi * x[k - 1] + rng.normal()
    return x


@pytest.mark.parametrize('phi', [0.0, 0.5, 0.8])
def test_tempering_recovers_the_autocorrelation_time_of_ar1_sequences(phi):
    """AR(1) with coefficient phi has tau = (1 + phi) / (1 - phi): 1, 3 and 9 updates."""
    rng = np.random.default_rng(1)
    seqs = [_ar1(phi, 400, rng) for _ in range(40)]
    tau = (1 + phi) / (1 - phi)
    assert C.integrated_autocorrelation(seqs) == pytest.approx(tau, rel=0.15)
    true, near, far = _synthetic(0.2)
    cal = C.fit(true, near, far, seqs)
    assert cal.looks_per_update == pytest.approx(1.0 / tau, rel=0.15)
    assert cal.effective_sigma == pytest.approx(cal.sigma * np.sqrt(tau), rel=0.1)
    assert cal.samples['sequences'] == 40 and cal.samples['sequence_updates'] == 16000


def test_log_ratio_sign_and_clip():
    cal = C.fit(*_synthetic(0.2))
    r = cal.log_ratio(np.array([0.95, 0.1, -1.0, np.nan]))
    assert r[0] > 1.0 and r[1] < -1.0          # looks like the truth / like a far place
    assert r[2] == -C.LOG_RATIO_CLIP and np.isnan(r[3])


def test_yaml_roundtrip_and_lookup_next_to_the_weights(tmp_path):
    weights = tmp_path / 'm.safetensors'
    weights.write_bytes(b'')
    assert C.find_calibration(weights) is None
    cal = C.fit(*_synthetic(0.2), model_identity='abc', command='rewag calibrate ...')
    path = cal.save(C.calibration_path(weights))
    assert path.name == 'm.calib.yaml'
    back = C.find_calibration(weights)
    assert back == cal
    assert C.find_calibration(weights, identity='abc') == cal
    assert C.find_calibration(weights, identity='other model') is None
    path.write_text('sigma: 0.3\n')
    with pytest.raises(ConfigError, match='rewag calibrate'):
        C.find_calibration(weights)


def test_sigma_precedence_and_errors():
    cal = C.fit(*_synthetic(0.2), [_ar1(0.5, 300, np.random.default_rng(2))])
    assert C.resolve_sigma(0.25, cal) == (0.25, 'measurement_sigma')
    assert C.resolve_sigma(None, cal) == (cal.sigma, 'calibration')
    assert C.resolve_sigma(None, cal, 1.0) == (pytest.approx(cal.effective_sigma), 'calibration')
    half = cal.sigma / cal.looks_per_update ** 0.25
    assert C.resolve_sigma(None, cal, 0.5)[0] == pytest.approx(half)
    assert C.resolve_sigma(float('nan'), None) == (C.UNCALIBRATED_SIGMA, 'uncalibrated')
    with pytest.raises(DataError):
        C.fit_sigma([0.5])
    with pytest.raises(ConfigError):
        C.Calibration(0.0, 1.0, 0.8, 0.1, 0.5, 0.1, 0.1, 0.2)
