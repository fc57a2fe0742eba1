"""
`LocalizerConfig`: every setting of a `rewag_ros.localization.localizer.Localizer`.

The node's ``localizer.*`` parameters, the generated ``config/geolocalizer.yaml`` and the
parameter tables are generated from these fields (default, range and description live here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from rewag_ros.base.config import check_ranges, param
from rewag_ros.base.errors import ConfigError
from rewag_ros.localization.lock import SUPPORTS
from rewag_ros.localization.particle_filter import check_init_sampler
from rewag_ros.localization.point_estimate import ESTIMATES

INIT_MODES = ('uniform', 'gaussian', 'pose')
ROAD_PRIOR = ('auto', 'always', 'never')
MEASUREMENT_TILES = (1, 4)


@dataclass(frozen=True)
class LocalizerConfig:
    """Everything that configures a `Localizer` (the node's parameters map onto these)."""

    particles: int = param(30000, 'number of particles (30,000 in the paper)', (1, 10_000_000))
    init_mode: Literal['uniform', 'gaussian', 'pose'] = param(
        'uniform', "initial particles: 'uniform' over the tile DB, 'gaussian' around init_mean "
        "with init_std_m, or 'pose' (all at init_mean)")
    init_mean: tuple[float, float] | None = param(
        None, 'initial (x, y) in the map frame, metres (gaussian / pose init)')
    init_std_m: float = param(900.0, 'isotropic std of the gaussian initialisation (m)',
                              (0.0, 1e6))
    dist_noise_frac: float = param(
        0.02, 'odometry translation noise as a fraction of distance', (0.0, 1.0))
    heading_noise_frac: float = param(
        0.01, 'heading noise per update as a fraction of a full turn', (0.0, 1.0))
    measurement_sigma: float | None = param(
        None, 'sigma of the Gaussian measurement model on (1 - cosine similarity), per update; '
        "unset: the weights' calibration (`rewag calibrate`), else 0.3 (0.4 for a warp field)",
        (1e-6, 10.0))
    # between the single-frame sigma (over-counts correlated frames: a confident lock 150 m
    # along a street on a real layout) and the fully tempered one (localizes ~3x slower); 0.5
    # also avoids that lock, but the city then needs ~50 updates instead of ~40 (doc/results.md)
    measurement_tempering: float = param(
        0.25, "calibrated sigma: exponent t of the calibration's looks per update in sigma / "
        'sqrt(looks^t) (0: single-frame sigma, 1: fully tempered for correlated frames)',
        (0.0, 1.0))
    measurement_outlier: float = param(
        0.0, 'outlier mixture weight z: p = (1 - z) N(1 - s; sigma) + z bounds what one bad '
        'frame costs (0: off)', (0.0, 0.999))
    measurement_tiles: int = param(
        1, 'tiles compared per particle: 1 (its own tile) or 4 (+ the 3 neighbours whose '
        'footprint holds it, similarities averaged)', (1, 4))
    # 4 and sigma 0.5: on the five simulator worlds of the field's sigma (doc/model.md) sooner
    # localized on 4 of 5 with no new wrong lock; 8 cells localized no sooner at twice the cost,
    # sigma 0.3-0.4 sooner still on three worlds but never on the rural one
    mode_check_modes: int = param(
        4, "with a field map: the heaviest tile-sized cells of the cloud re-scored per update "
        "by the field's teacher (the view-warp matcher) on the map's imagery, about 25 ms a "
        'cell, none once one cell holds 99 % of the weight (0: off; else 2-32)', (0, 32))
    mode_check_sigma: float = param(
        0.5, 'sigma of the Gaussian measurement model on (1 - teacher cosine) of the mode '
        'check', (1e-3, 10.0))
    update_min_d: float = param(5.0, 'filter update after this much translation (m)',
                                (0.0, 1000.0))
    update_min_a: float = param(0.35, 'filter update after this much rotation (rad)',
                                (0.0, 2 * math.pi))
    # 0.1, not the textbook 0.5: rarer resampling keeps more hypotheses alive while consecutive,
    # correlated frames favour one place (doc/city.md: it fixed the one city wrong lock)
    resample_threshold: float = param(0.1, 'resample when ESS < threshold * N', (0.0, 1.0))
    resampler: Literal['systematic', 'stratified', 'multinomial'] = param(
        'systematic', 'resampling scheme')
    alpha_slow: float = param(
        0.0, 'AMCL-style slow likelihood average rate (0 disables injection)', (0.0, 1.0))
    alpha_fast: float = param(0.0, 'AMCL-style fast likelihood average rate', (0.0, 1.0))
    roughening_m: float = param(
        0.0, 'std of the jitter added to every particle after resampling (m, 0: off)',
        (0.0, 1000.0))
    # the road prior is on wherever a road map exists: on the real street layouts of the
    # generalization protocol it is what brings localization within 60 updates (doc/filter.md)
    road_prior: Literal['auto', 'always', 'never'] = param(
        'auto', "use the tile DB's drivable-area map (`rewag db drivable`) as a prior: particles "
        'start, re-start and are injected on roads only, and lose drivable_penalty nats per '
        "update off them; 'auto': when the DB has the map, 'always': require it, 'never'")
    drivable_penalty: float = param(
        1.0, 'with the road prior: log-weight (nats) a particle off the roads loses per update '
        '(0: start on roads only)', (0.0, 100.0))
    init_heading_tolerance_deg: float = param(
        22.5, 'with the road prior: start particles only on roads running within this angle of '
        'the compass heading (deg; 0: any road)', (0.0, 90.0))
    init_sampler: Literal['random', 'sobol'] = param(
        'sobol', "initial, re-initialised and injected particles: 'random' (i.i.d.) or "
        "'sobol' (scrambled Sobol, quasi-random: even coverage, same distribution)")
    # 'cluster' by default: while the cloud is split, the mean lies between the modes, often
    # on neither; the heaviest mode is at the truth much earlier (the city, the protocol).
    estimate: Literal['mean', 'cluster'] = param(
        'cluster', "reported position: 'mean' of all particles, or 'cluster': the mean of the "
        "heaviest tile-sized cell and its neighbours, as AMCL reports (the covariance is the "
        "whole cloud's about it either way)")
    converged_spread_m: float | None = param(
        None, 'converged when the RMS spread is below this (m); unset: the tile size')
    lock_alarm_nats: float = param(
        6.0, 'evidence against a lock (calibrated nats, CUSUM) at which it is declared lost and '
        'the particles are re-spread (0: no lock monitoring)', (0.0, 1000.0))
    lock_confirm_nats: float = param(
        2.0, 'evidence for a collapsed cloud (calibrated nats) before it is reported as a lock '
        "('tracking', converged)", (0.0, 1000.0))
    lock_support: Literal['place', 'collapse'] = param(
        'place', "evidence that confirms a lock: 'place': the reported place's (the particles "
        'within 1.5 tiles of it) since it became the estimate, also before the cloud collapsed '
        "onto it; 'collapse': the whole cloud's since it collapsed")
    lock_respread_fraction: float = param(
        0.9, 'fraction of the particles re-spread over the map when a lock is lost',
        (0.01, 1.0))
    seed: int = param(0, 'random seed of the filter (same seed -> same particles)',
                      (0, 2**31 - 1))
    variant: Literal['auto', 'rewag', 'heading_only', 'wag'] = param(
        'auto', "network variant the weights must be ('auto': whatever they are)")

    def __post_init__(self):
        check_ranges(self)
        if self.init_mode not in INIT_MODES:
            raise ConfigError(f'init_mode {self.init_mode!r} unknown; valid: {list(INIT_MODES)}')
        if self.init_mode in ('gaussian', 'pose') and self.init_mean is None:
            raise ConfigError(f'init_mode {self.init_mode!r} needs init_mean (x, y)')
        if self.road_prior not in ROAD_PRIOR:
            raise ConfigError(f'road_prior {self.road_prior!r} unknown; valid: {list(ROAD_PRIOR)}')
        check_init_sampler(self.init_sampler)   # early: the node validates parameters with it
        if self.estimate not in ESTIMATES:
            raise ConfigError(f'estimate {self.estimate!r} unknown; valid: {list(ESTIMATES)}')
        if self.lock_support not in SUPPORTS:
            raise ConfigError(f'lock_support {self.lock_support!r} unknown; valid: '
                              f'{list(SUPPORTS)}')
        if self.mode_check_modes == 1:
            raise ConfigError('mode_check_modes: 1 compares one place with nothing; set 0 '
                              '(off) or 2-32')
        if self.measurement_tiles not in MEASUREMENT_TILES:
            raise ConfigError(f'measurement_tiles must be one of {list(MEASUREMENT_TILES)}, '
                              f'got {self.measurement_tiles}')


def road_prior_on(cfg: LocalizerConfig, db) -> bool:
    """Whether a `Localizer` on ``db`` uses the road prior (``road_prior``, the DB's road map)."""
    if cfg.road_prior == 'never':
        return False
    drivable = db.drivable
    if drivable is None:
        if cfg.road_prior == 'always':
            raise ConfigError(f"road_prior: always needs a drivable-area map in the tile DB "
                              f"{db.path}; add one with `rewag db drivable (--osm "
                              f"FILE.osm.pbf | --world WORLD) --db DB` or set road_prior: "
                              f"auto | never")
        return False
    if cfg.init_heading_tolerance_deg > 0 and drivable.directions is None:
        raise ConfigError(f'init_heading_tolerance_deg needs road directions in '
                          f'{db.path}/drivable.npz (an older file); rebuild it with '
                          f'`rewag db drivable (--osm FILE.osm.pbf | --world WORLD) --db DB` '
                          f'or set init_heading_tolerance_deg: 0')
    return True
