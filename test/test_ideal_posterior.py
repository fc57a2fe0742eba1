"""The ideal shifted-path posterior of `rewag eval --ideal-posterior`."""

import json
from types import SimpleNamespace

import numpy as np
import pytest

from rewag_ros.base.errors import ConfigError
from rewag_ros.cli.main import main as rewag
from rewag_ros.evaluation.bag_eval import EvalConfig
from rewag_ros.evaluation.ideal_posterior import IdealPosterior, IdealPosteriorConfig
from rewag_ros.io.bag_reader import read_drive
from rewag_ros.localization.measurement import GaussianMeasurementModel
from rewag_ros.localization.motion import MotionModel
from rewag_ros.localization.particle_filter import ParticleFilter
from rewag_ros.sim.drive import DriveConfig
from rewag_ros.sim.drive import main as drive_main
from rewag_ros.sim.world import World


class _FlatLocalizer:
    """A network that finds every place equally similar: the posterior stays the prior."""

    db = SimpleNamespace(tile_size_m=60.0)
    cfg = SimpleNamespace(seed=3)
    road_prior = False
    measurement = GaussianMeasurementModel(0.3, 0.0)

    def __init__(self):
        self.filter = ParticleFilter(
            (-1e4, -1e4, 1e4, 1e4), 10, motion=MotionModel(0.02, 0.01), resample_threshold=0.1,
            resampler='systematic', alpha_slow=0.0, alpha_fast=0.0, roughening_m=0.0,
            converged_spread_m=60.0, init_sampler='random', seed=0)

    def similarity_at(self, base, xy, heading_yaw):
        return np.full(len(xy), 0.5)

    def map_log_likelihood(self, xy):
        return np.zeros(len(xy))


class _TwoRoadsLocalizer(_FlatLocalizer):
    """Flat network, and a road map of two 20 m x 2 m patches: at the truth and 102 m north."""

    def map_log_likelihood(self, xy):
        x, y = np.asarray(xy).T
        road = (np.abs(x) < 10) & ((np.abs(y) < 1) | (np.abs(y - 102) < 1))
        return np.where(road, 0.0, -5.0)


def test_flat_evidence_leaves_the_prior():
    """Uninformative frames: the posterior is the Gaussian start, so its moments are known."""
    std, mean = 200.0, np.array([300.0, -400.0])
    ideal = IdealPosterior(IdealPosteriorConfig(spacing_m=10.0, subgrid=2, radius_m=2000.0,
                                                max_updates=3), _FlatLocalizer(), mean, std)
    truth = np.array([0.0, 0.0])
    rows = [ideal.add(None, truth, 0.0) for _ in range(4)]
    assert rows[-1] is None                       # max_updates
    r = rows[2]
    assert r['error_m'] == pytest.approx(500.0, abs=1.0)          # |mean - truth|
    assert r['spread_m'] == pytest.approx(np.sqrt(2) * std, rel=0.01)
    res = ideal.result(60.0)
    assert res['updates'] == 3 and res['convergence_step'] is None
    assert res['hypotheses'] == len(ideal.offsets) > 100_000


def test_the_grid_does_not_favour_the_truth():
    """A wrong place between the 5 m lattice points is on the road as much as the truth."""
    def near_truth(cfg):
        ideal = IdealPosterior(cfg, _TwoRoadsLocalizer(), (0.0, 50.0), 1e5)
        for _ in range(5):
            ideal.add(None, np.zeros(2), 0.0)
        w = np.exp(ideal.log_post - ideal.log_post.max())
        return w[np.hypot(*ideal.offsets.T) < 30].sum() / w.sum()

    fair = IdealPosteriorConfig(radius_m=150.0)               # 1 m map terms, random phase
    assert near_truth(fair) == pytest.approx(0.5, abs=0.01)
    # the first version (lattice on the truth, map terms per 5 m point) kept only the truth
    aligned = IdealPosteriorConfig(radius_m=150.0, subgrid=1, grid_phase='truth')
    assert near_truth(aligned) > 0.999


def test_config_errors():
    with pytest.raises(ConfigError, match='spacing_m'):
        IdealPosteriorConfig(spacing_m=0.0)
    with pytest.raises(ConfigError, match="valid: \\['random', 'truth'\\]"):
        IdealPosteriorConfig(grid_phase='lattice')
    with pytest.raises(ConfigError, match='subgrid'):
        IdealPosteriorConfig(subgrid=0)
    with pytest.raises(ConfigError, match="needs the 'offset' start"):
        EvalConfig(ideal_posterior=True, init='uniform')
    with pytest.raises(ConfigError, match='Gaussian start'):
        IdealPosterior(IdealPosteriorConfig(), _FlatLocalizer(), (0.0, 0.0), 0.0)


def test_eval_ideal_posterior_with_the_shipped_model(tmp_path):
    """Real network on a held-out drive: the filter is unchanged, the ideal finds the truth."""
    from rewag_ros.base.paths import default_paths
    weights = default_paths()['model']
    World.procedural(seed=7778, size_km=0.6).save(tmp_path / 'world')
    drive_main(DriveConfig(seed=78, length_m=200.0, contact_sheet=False), tmp_path / 'world',
               tmp_path / 'bag')
    gt = read_drive(tmp_path / 'bag', load_images=False).gt_pose[:, :2]
    lo, hi = gt.min(0) - 250.0, gt.max(0) + 250.0
    assert rewag(['db', 'build', '--weights', str(weights), '--world', str(tmp_path / 'world'),
                  '--bounds', *map(str, (*lo, *hi)), '--out', str(tmp_path / 'db')]) == 0
    (tmp_path / 'ideal.yaml').write_text('ideal:\n  spacing_m: 10.0\n  radius_m: 300.0\n')

    def run(out, *extra):
        assert rewag(['eval', '--db', str(tmp_path / 'db'), '--weights', str(weights),
                      '--bag', str(tmp_path / 'bag'), '--particles', '3000',
                      '--init-offset-m', '100', '--init-std-m', '80', '--seed', '1',
                      '--config', str(tmp_path / 'ideal.yaml'), '--out', str(out),
                      *extra]) == 0
        return json.loads((out / 'metrics.json').read_text())

    plain = run(tmp_path / 'plain', '--no-plots')
    m = run(tmp_path / 'ideal', '--ideal-posterior')
    assert m['error_m'] == plain['error_m'] and m['std_m'] == plain['std_m']
    assert 'ideal_posterior' not in plain
    ideal = m['ideal_posterior']
    assert ideal['updates'] == m['steps'] == len(ideal['spread_m'])
    # 10 m similarity cells within 300 m, 2 m map offsets (subgrid 5)
    assert 0 < ideal['similarity_cells'] <= np.pi * 31 ** 2 + 200
    assert 20 * ideal['similarity_cells'] <= ideal['hypotheses'] <= 25 * np.pi * 150 ** 2
    assert ideal['weight_near_truth'][-1] > 0.9, ideal['weight_near_truth']
    assert ideal['error_m'][-1] < 30.0
    assert ideal['convergence_step'] is not None
    assert (tmp_path / 'ideal' / 'ideal_posterior.png').read_bytes()[:4] == b'\x89PNG'
