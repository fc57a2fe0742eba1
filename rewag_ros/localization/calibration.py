"""
Measurement-model calibration: the similarity likelihood fitted from data (``rewag calibrate``).

The filter's measurement model is a Gaussian on the distance of the cosine similarity ``s`` from
a perfect match, ``log p(z | x) = -(1 - s)^2 / (2 sigma^2)``. A `Calibration` fits it from
held-out data instead of a hand-set ``sigma``:

* ``sigma`` is the maximum-likelihood fit of that Gaussian to the similarities at the TRUE
  pose, ``sigma^2 = mean((1 - s_true)^2)`` (`fit_sigma`);
* ``looks_per_update`` tempers it for consecutive frames, which are far from independent (10 m
  apart, mostly the same tile): along a drive, the per-update log-likelihood difference between
  the truth and a wrong hypothesis that moves with the robot is autocorrelated; its integrated
  autocorrelation time ``tau`` (`integrated_autocorrelation`) is the number of updates that
  carry one independent look, so each update counts ``1 / tau`` of a look
  (``looks_per_update``). The lock monitor always tempers its evidence by it. The particle
  weights use ``sigma / sqrt(looks_per_update ** t)`` (`tempered_sigma`, ``t`` =
  ``localizer.measurement_tempering``): ``t = 1`` is the fully tempered
  ``effective_sigma``, the default ``t = 0`` the single-frame ``sigma``, whose over-counting of
  correlated frames the lock monitor guards against (fully tempered weights localized 5x
  slower on the calibration world, doc/filter.md);
* the similarity distributions (mean, std) at the true pose, at NEAR wrong poses (the tiles
  whose footprint also holds the camera, the semi-positives) and at FAR wrong poses (other
  tiles under the same pose, the negatives) feed the lock monitor: `log_ratio` is the
  per-observation log-likelihood ratio "this particle is at the truth" vs "at a far wrong place".

A calibration is stored as YAML next to the weights, ``<weights stem>.calib.yaml``
(`calibration_path`); `find_calibration` returns it when present, and the node, ``rewag eval``
and the demo use it by default (``localizer.measurement_sigma`` set by hand overrides it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml

from rewag_ros.base.errors import ConfigError, DataError

CALIB_SUFFIX = '.calib.yaml'
FORMAT_VERSION = 1
LOG_RATIO_CLIP = 4.0          # nats: what one observation can say for or against a lock
MIN_LOOKS = 0.02              # tempering never counts an update as less than 1/50 of a look
MAX_LAG = 50                  # longest autocorrelation lag summed (updates)


def fit_sigma(sim_true) -> float:
    """Return the ML sigma of ``N(1 - s; 0, sigma)`` on true-pose similarities ``(M,)``."""
    s = np.asarray(sim_true, dtype=float)
    s = s[np.isfinite(s)]
    if s.size < 2:
        raise DataError(f'need at least 2 finite true-pose similarities, got {s.size}')
    return float(np.sqrt(np.mean(np.square(1.0 - s))))


def integrated_autocorrelation(series, max_lag: int = MAX_LAG) -> float:
    """
    Pooled integrated autocorrelation time ``tau >= 1`` of several 1-D series.

    Each series ``(K_j,)`` is centred on its own mean; the lag-``j`` autocorrelations are pooled
    over all series, and ``tau = 1 + 2 sum_j rho_j`` over the initial positive run of ``rho``
    (Geyer's truncation: stop at the first lag whose correlation is not positive).
    """
    xs = [np.asarray(x, dtype=float) for x in series]
    xs = [x[np.isfinite(x)] - np.mean(x[np.isfinite(x)]) for x in xs if np.isfinite(x).sum() > 2]
    if not xs:
        raise DataError('need at least one series of 3 or more finite values')
    var = sum(float(np.dot(x, x)) for x in xs)
    if var <= 0:
        return 1.0
    tau = 1.0
    for lag in range(1, max_lag + 1):
        num = sum(float(np.dot(x[:-lag], x[lag:])) for x in xs if x.size > lag)
        rho = num / var
        if rho <= 0:
            break
        tau += 2.0 * rho
    return float(tau)


def _normal(s) -> tuple[float, float]:
    s = np.asarray(s, dtype=float)
    s = s[np.isfinite(s)]
    if s.size < 2:
        raise DataError(f'need at least 2 finite similarities per class, got {s.size}')
    return float(np.mean(s)), float(max(np.std(s), 1e-3))


@dataclass(frozen=True)
class Calibration:
    """Fitted measurement model of one set of weights (see module docstring)."""

    sigma: float
    looks_per_update: float
    true_mean: float
    true_std: float
    near_mean: float
    near_std: float
    far_mean: float
    far_std: float
    samples: dict = dataclasses.field(default_factory=dict)
    model_identity: str = ''
    command: str = ''

    def __post_init__(self):
        if not self.sigma > 0:
            raise ConfigError(f'calibration sigma must be > 0, got {self.sigma}')
        if not MIN_LOOKS <= self.looks_per_update <= 1.0:
            raise ConfigError(f'calibration looks_per_update must be in [{MIN_LOOKS}, 1], got '
                              f'{self.looks_per_update}')

    @property
    def effective_sigma(self) -> float:
        """Per-update sigma of the tempered model: ``sigma / sqrt(looks_per_update)``."""
        return self.sigma / float(np.sqrt(self.looks_per_update))

    def tempered_sigma(self, tempering: float) -> float:
        """``sigma / sqrt(looks_per_update ** tempering)``: 0 single-frame, 1 fully tempered."""
        if not 0.0 <= tempering <= 1.0:
            raise ConfigError(f'measurement tempering must be in [0, 1], got {tempering}')
        return self.sigma / float(np.sqrt(self.looks_per_update ** tempering))

    def log_ratio(self, similarity) -> np.ndarray:
        """
        Similarities ``(N,)`` -> ``log N(s; true) - log N(s; far)`` ``(N,)``, clipped.

        Positive: the similarity looks like the true pose; negative: like a far wrong place.
        Clipped to ``+-LOG_RATIO_CLIP`` nats (a Gaussian tail must not decide alone); NaN
        (no tile) stays NaN.
        """
        s = np.asarray(similarity, dtype=np.float64)
        zt = (s - self.true_mean) / self.true_std
        zf = (s - self.far_mean) / self.far_std
        r = 0.5 * (zf * zf - zt * zt) + np.log(self.far_std / self.true_std)
        return np.clip(r, -LOG_RATIO_CLIP, LOG_RATIO_CLIP)

    def to_dict(self) -> dict:
        """YAML-safe dict."""
        d = dataclasses.asdict(self)
        d['format_version'] = FORMAT_VERSION
        d['effective_sigma'] = self.effective_sigma
        return d

    def save(self, path: str | Path) -> Path:
        """Write the calibration YAML to ``path``."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        head = ('# Measurement-model calibration (rewag calibrate); the node, rewag eval and '
                'the demo\n# use it for the weights next to it. Reproduce: see `command`.\n')
        path.write_text(head + yaml.safe_dump(self.to_dict(), sort_keys=False))
        return path

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        """Read a calibration YAML written by `save`."""
        path = Path(path)
        try:
            d = yaml.safe_load(path.read_text())
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f'cannot read calibration {path}: {exc}') from exc
        if not isinstance(d, dict) or d.get('format_version') != FORMAT_VERSION:
            raise ConfigError(f'{path} is not a calibration of format {FORMAT_VERSION}; '
                              'rewrite it with `rewag calibrate`')
        names = {f.name for f in dataclasses.fields(cls)}
        try:
            return cls(**{k: v for k, v in d.items() if k in names})
        except TypeError as exc:
            raise ConfigError(f'calibration {path} is incomplete ({exc}); rewrite it with '
                              '`rewag calibrate`') from exc


def fit(sim_true, sim_near, sim_far, sequences=(), **extra) -> Calibration:
    """
    Fit a `Calibration` from similarity samples.

    ``sim_true`` ``(M,)``: at the true pose; ``sim_near`` / ``sim_far``: at near / far wrong
    poses; ``sequences``: per-update log-likelihood differences (truth minus a wrong
    hypothesis) along drives, one ``(K,)`` series per (drive, hypothesis) - empty: every
    update is taken as one independent look. ``extra`` goes into the record (provenance).
    """
    sigma = fit_sigma(sim_true)
    seqs = list(sequences)
    tau = integrated_autocorrelation(seqs) if seqs else 1.0
    tm, ts = _normal(sim_true)
    nm, ns = _normal(sim_near)
    fm, fs = _normal(sim_far)
    samples = {'true': int(np.isfinite(np.asarray(sim_true, float)).sum()),
               'near': int(np.isfinite(np.asarray(sim_near, float)).sum()),
               'far': int(np.isfinite(np.asarray(sim_far, float)).sum()),
               'sequences': len(seqs), 'sequence_updates': int(sum(len(s) for s in seqs)),
               'autocorrelation_time_updates': float(tau)}
    return Calibration(sigma=sigma, looks_per_update=float(np.clip(1.0 / tau, MIN_LOOKS, 1.0)),
                       true_mean=tm, true_std=ts, near_mean=nm, near_std=ns, far_mean=fm,
                       far_std=fs, samples=samples, **extra)


def calibration_path(weights: str | Path) -> Path:
    """Return where the calibration of ``weights`` lives: ``<weights stem>.calib.yaml``."""
    w = Path(weights)
    return w.with_name(w.stem + CALIB_SUFFIX)


def find_calibration(weights: str | Path | None, identity: str = '') -> Calibration | None:
    """
    Return the calibration stored next to ``weights``, or None if there is none.

    With ``identity`` (`RewagModel.identity` of the model in use) a calibration fitted for
    another model (other weights, or these weights run as another variant) is not used: None.
    """
    if not weights:
        return None
    path = calibration_path(weights)
    if not path.is_file():
        return None
    cal = Calibration.load(path)
    if identity and cal.model_identity and cal.model_identity != identity:
        return None
    return cal


UNCALIBRATED_SIGMA = 0.3      # per-update sigma when neither a calibration nor a sigma is given


def resolve_sigma(sigma: float | None, calibration: Calibration | None,
                  tempering: float = 0.0, uncalibrated: float = UNCALIBRATED_SIGMA
                  ) -> tuple[float, str]:
    """
    Return the per-update sigma of the filter and where it comes from.

    A hand-set ``sigma`` wins ('measurement_sigma'); else the calibration's
    `Calibration.tempered_sigma` ``(tempering)`` ('calibration'); else ``uncalibrated``
    (`UNCALIBRATED_SIGMA` for the network; 'uncalibrated').
    """
    if sigma is not None and np.isfinite(sigma):
        return float(sigma), 'measurement_sigma'
    if calibration is not None:
        return calibration.tempered_sigma(tempering), 'calibration'
    return float(uncalibrated), 'uncalibrated'
