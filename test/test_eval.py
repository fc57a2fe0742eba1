"""End-to-end offline evaluation: world -> drive bag -> tile DB -> `rewag eval` -> metrics."""

import json
from pathlib import Path

import numpy as np
import pytest

from rewag_ros.cli.main import main as rewag
from rewag_ros.io.bag_reader import read_drive
from rewag_ros.model import ModelConfig, build_model, save_model
from rewag_ros.sim.drive import DriveConfig
from rewag_ros.sim.drive import main as drive_main
from rewag_ros.sim.world import World

# Stated accuracy of the shipped model on the held-out drive below (see doc/filter.md).
FINAL_ERROR_BOUND_M = 30.0


@pytest.fixture(scope='module')
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp('eval')
    World.procedural(seed=11, size_km=0.5).save(root / 'world')
    drive_main(DriveConfig(seed=11, length_m=120.0, contact_sheet=False), root / 'world',
               root / 'bag')
    weights = save_model(build_model(ModelConfig(backbone='tiny'), seed=0),
                         root / 'tiny.safetensors')
    # Only the area around the drive (keeps the test fast): a --bounds sub-area of the world.
    gt = read_drive(root / 'bag', load_images=False).gt_pose[:, :2]
    lo, hi = gt.min(0) - 100.0, gt.max(0) + 100.0
    assert rewag(['db', 'build', '--weights', str(weights), '--world', str(root / 'world'),
                  '--bounds', *map(str, (*lo, *hi)), '--out', str(root / 'db')]) == 0
    return root, weights


def _eval(root, weights, out, *extra):
    return rewag(['eval', '--db', str(root / 'db'), '--weights', str(weights), '--bag',
                  str(root / 'bag'), '--particles', '2000', '--init-offset-m', '100',
                  '--init-std-m', '80', '--seed', '3', '--out', str(out), *extra])


def test_eval_writes_metrics_and_plots(scene):
    root, weights = scene
    out = root / 'report'
    assert _eval(root, weights, out) == 0
    m = json.loads((out / 'metrics.json').read_text())
    for key in ('final_error_m', 'mean_error_m', 'final_std_m', 'converged_step', 'steps',
                'localized_step', 'wrong_lock', 'wrong_lock_updates', 'state', 'sigma',
                'sigma_source', 'error_m', 'std_m', 'timings', 'update_ms'):
        assert key in m
    bag = read_drive(root / 'bag', load_images=False)
    # update_min_d = 5 m and a frame every 10 m: every frame is an update.
    assert m['steps'] == len(bag.frame_t) == len(m['error_m']) == len(m['std_m'])
    truth = bag.gt_at(np.asarray(m['update_t']))[:, :2]
    err = np.hypot(*(np.asarray(m['estimate_xy']) - truth).T)
    np.testing.assert_allclose(m['error_m'], err, atol=1e-6)
    assert m['final_error_m'] == pytest.approx(err[-1])
    assert m['converged_step'] is None or 1 <= m['converged_step'] <= m['steps']
    # a converged (spread below one tile) update more than one tile off is a wrong lock
    wrong = (np.asarray(m['std_m']) < 60.0) & (err >= 60.0)
    assert m['wrong_lock'] == bool(wrong.any()) and m['wrong_lock_updates'] == int(wrong.sum())
    assert set(m['state']) <= {'global_search', 'tracking', 'lost'}
    assert m['timings']['update_given_base']['median_ms'] > 0
    for name in ('trajectory', 'error', 'spread', 'particles'):
        assert (out / f'{name}.png').read_bytes()[:4] == b'\x89PNG'
    assert '| bag | rewag |' in (out / 'table.md').read_text()
    # Same seed, same bag -> same numbers.
    assert _eval(root, weights, root / 'again', '--no-plots') == 0
    m2 = json.loads((root / 'again' / 'metrics.json').read_text())
    assert m2['error_m'] == m['error_m'] and m2['std_m'] == m['std_m']


def test_variant_all_table(scene):
    root, weights = scene
    out = root / 'all'
    assert _eval(root, weights, out, '--variant', 'all', '--no-plots', '--max-updates',
                 '3') == 0
    table = (out / 'table.md').read_text()
    for v in ('rewag', 'heading_only', 'wag'):
        assert f'| bag | {v} |' in table
        assert (out / f'bag_{v}' / 'metrics.json').is_file()
    assert json.loads((out / 'bag_wag' / 'metrics.json').read_text())['steps'] == 3


def test_the_saved_config_is_the_one_that_ran(scene):
    """eval_config.yaml holds the starts given on the command line (600/300, not 1300/900)."""
    import yaml
    root, weights = scene
    out = root / 'provenance'
    assert rewag(['eval', '--db', str(root / 'db'), '--weights', str(weights), '--bag',
                  str(root / 'bag'), '--particles', '500', '--init-offset-m', '600',
                  '--init-std-m', '300', '--max-updates', '2', '--no-plots',
                  '--out', str(out)]) == 0
    saved = yaml.safe_load((out / 'eval_config.yaml').read_text())
    m = json.loads((out / 'metrics.json').read_text())
    assert (saved['init_offset_m'], saved['init_std_m']) == (600.0, 300.0)
    assert (m['init_offset_m'], m['init_std_m']) == (600.0, 300.0)
    assert saved['localizer']['particles'] == 500 and saved['max_updates'] == 2
    # --init uniform replaces the old negative-offset spelling: the first spread is the map's
    assert rewag(['eval', '--db', str(root / 'db'), '--weights', str(weights), '--bag',
                  str(root / 'bag'), '--particles', '500', '--init', 'uniform',
                  '--max-updates', '1', '--no-plots', '--out', str(root / 'uniform')]) == 0
    assert 'init: uniform' in (root / 'uniform' / 'eval_config.yaml').read_text()
    first = json.loads((root / 'uniform' / 'metrics.json').read_text())['std_m'][0]
    assert first > 60.0       # spread over the map (a pose start would be ~0)


def test_eval_refuses_db_of_other_weights(scene, capsys):
    root, _ = scene
    other = save_model(build_model(ModelConfig(backbone='tiny'), seed=1),
                       root / 'other.safetensors')
    assert _eval(root, other, root / 'bad') == 1
    assert 'rebuild the database' in capsys.readouterr().err
    # without --weights one file cannot serve every variant
    assert rewag(['eval', '--db', str(root / 'db'), '--bag', str(root / 'bag'), '--variant',
                  'all', '--out', str(root / 'all')]) == 1
    assert 'give --weights (VARIANT=W for --variant all)' in capsys.readouterr().err


def test_shipped_weights_localize_a_held_out_drive(tmp_path):
    """The shipped default model + the filter localise a drive in a world never trained on."""
    from rewag_ros.base.paths import default_paths
    weights = default_paths()['model']
    World.procedural(seed=7777, size_km=0.6).save(tmp_path / 'world')
    drive_main(DriveConfig(seed=77, length_m=400.0, contact_sheet=False), tmp_path / 'world',
               tmp_path / 'bag')
    assert rewag(['db', 'build', '--weights', str(weights), '--world', str(tmp_path / 'world'),
                  '--out', str(tmp_path / 'db')]) == 0
    # no --weights: the shipped network, as the database holds no field map
    assert rewag(['eval', '--db', str(tmp_path / 'db'), '--bag',
                  str(tmp_path / 'bag'), '--particles', '10000', '--init-offset-m', '200',
                  '--init-std-m', '150', '--seed', '0', '--no-plots',
                  '--out', str(tmp_path / 'report')]) == 0
    m = json.loads((tmp_path / 'report' / 'metrics.json').read_text())
    assert Path(m['weights']).resolve() == weights.resolve()
    assert m['converged_step'] is not None and not m['wrong_lock']
    assert m['final_error_m'] < FINAL_ERROR_BOUND_M, m['error_m']
    assert m['localized']


def test_drivable_prior_from_the_world_roads(scene, tmp_path, capsys):
    """`rewag db drivable` rasterises the world's roads; the drive stays on them; eval uses it."""
    import shutil

    from rewag_ros.maps.tile_db import TileDatabase
    root, weights = scene
    db = tmp_path / 'db'
    shutil.copytree(root / 'db', db)
    assert rewag(['db', 'drivable', '--world', str(root / 'world'), '--db', str(db)]) == 0
    m = TileDatabase.open(db).drivable
    assert m is not None and 0.05 < m.fraction < 0.8
    gt = read_drive(root / 'bag', load_images=False).gt_pose[:, :2]
    assert m.contains(gt).all()                   # the vehicle drives on the drivable area
    cfg = tmp_path / 'prior.yaml'
    cfg.write_text('localizer:\n  drivable_penalty: 3.0\n')
    out = tmp_path / 'report'
    assert rewag(['eval', '--db', str(db), '--weights', str(weights), '--bag', str(root / 'bag'),
                  '--particles', '2000', '--init-offset-m', '100', '--init-std-m', '80',
                  '--seed', '3', '--no-plots', '--config', str(cfg), '--out', str(out)]) == 0
    assert 'drivable_penalty: 3.0' in (out / 'eval_config.yaml').read_text()
    assert json.loads((out / 'metrics.json').read_text())['steps'] > 0
    # Without a map in the DB, requiring the road prior is refused with the fix in the message.
    cfg.write_text('localizer:\n  road_prior: always\n')
    assert rewag(['eval', '--db', str(root / 'db'), '--weights', str(weights), '--bag',
                  str(root / 'bag'), '--no-plots', '--config', str(cfg), '--out',
                  str(tmp_path / 'refused')]) != 0
    err = capsys.readouterr().err
    assert 'rewag db drivable (--osm FILE.osm.pbf | --world WORLD) --db DB' in err
    # The road start: the truth always lies on a road running along its heading (so the
    # restricted start never excludes it); eval uses it by default and with the shipped config.
    pose = read_drive(root / 'bag', load_images=False).gt_pose
    along = [m.contains(p[None, :2], p[2], np.radians(22.5))[0] for p in pose]
    assert np.mean(along) > 0.95, np.mean(along)
    shipped = Path(__file__).resolve().parents[1] / 'config' / 'road_prior.yaml'
    for name, extra in (('default', []), ('road_prior', ['--config', str(shipped)])):
        out = tmp_path / name      # the default uses the DB's road map; the config requires it
        assert rewag(['eval', '--db', str(db), '--weights', str(weights), '--bag',
                      str(root / 'bag'), '--particles', '2000', '--init-offset-m', '100',
                      '--init-std-m', '80', '--seed', '3', '--no-plots', *extra,
                      '--out', str(out)]) == 0
        used = (out / 'eval_config.yaml').read_text()
        assert f"road_prior: {'always' if extra else 'auto'}" in used
        assert 'init_heading_tolerance_deg: 22.5' in used and 'init_sampler: sobol' in used
        metrics = json.loads((out / 'metrics.json').read_text())
        assert metrics['steps'] > 0 and metrics['road_prior'] is True
