"""`rewag calibrate` end to end: pairs + drive -> <weights>.calib.yaml, used by `rewag eval`."""

import json

import pytest
import yaml
from model_fixtures import make_vigor_fixture

from rewag_ros.cli.main import main as rewag
from rewag_ros.io.bag_reader import read_drive
from rewag_ros.localization.calibration import Calibration, calibration_path
from rewag_ros.model import ModelConfig, build_model, load_model, save_model
from rewag_ros.sim.drive import DriveConfig
from rewag_ros.sim.drive import main as drive_main
from rewag_ros.sim.world import World


@pytest.fixture(scope='module')
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp('calib')
    World.procedural(seed=13, size_km=0.5).save(root / 'world')
    drive_main(DriveConfig(seed=13, length_m=150.0, contact_sheet=False), root / 'world',
               root / 'bag')
    weights = save_model(build_model(ModelConfig(backbone='tiny'), seed=0),
                         root / 'tiny.safetensors')
    gt = read_drive(root / 'bag', load_images=False).gt_pose[:, :2]
    lo, hi = gt.min(0) - 150.0, gt.max(0) + 150.0
    assert rewag(['db', 'build', '--weights', str(weights), '--world', str(root / 'world'),
                  '--bounds', *map(str, (*lo, *hi)), '--out', str(root / 'db')]) == 0
    make_vigor_fixture(root / 'pairs', n=24)
    split = root / 'pairs' / 'splits' / 'Simville'       # every pair, as `rewag sim pairs` writes
    (split / 'pano_label_balanced.txt').write_text(
        ''.join((split / f'same_area_balanced_{k}.txt').read_text() for k in ('train', 'test')))
    return root, weights


def test_calibrate_writes_the_yaml_next_to_the_weights_and_eval_uses_it(scene, capsys):
    root, weights = scene
    assert rewag(['calibrate', '--weights', str(weights), '--data', str(root / 'pairs'),
                  '--bag', str(root / 'bag'), '--db', str(root / 'db'),
                  '--hypotheses', '4', '--offset-m', '60', '120']) == 0
    path = calibration_path(weights)
    assert path.is_file() and path.with_suffix('.png').read_bytes()[:4] == b'\x89PNG'
    cal = Calibration.load(path)
    raw = yaml.safe_load(path.read_text())
    assert raw['effective_sigma'] == pytest.approx(cal.sigma / cal.looks_per_update ** 0.5)
    assert cal.model_identity == load_model(weights).identity
    assert cal.samples['true'] == 24 and cal.samples['sequences'] >= 1
    assert cal.command.startswith('rewag calibrate --weights')
    assert 'sigma' in capsys.readouterr().out

    def run(out, *extra):
        assert rewag(['eval', '--db', str(root / 'db'), '--weights', str(weights), '--bag',
                      str(root / 'bag'), '--particles', '500', '--init-offset-m', '50',
                      '--init-std-m', '40', '--no-plots', '--max-updates', '4',
                      '--out', str(out), *extra]) == 0
        return json.loads((out / 'metrics.json').read_text())
    m = run(root / 'ev_cal')
    assert m['sigma_source'] == 'calibration'
    assert m['sigma'] == pytest.approx(cal.tempered_sigma(0.25))    # the default tempering
    assert m['calibration']['model_identity'] == cal.model_identity
    assert len(m['lock_evidence']) == m['steps'] == 4
    m = run(root / 'ev_hand', '--measurement-sigma', '0.25')          # explicit override
    assert m['sigma_source'] == 'measurement_sigma' and m['sigma'] == 0.25


def test_calibrate_refuses_a_bag_without_its_db(scene, capsys):
    root, weights = scene
    assert rewag(['calibrate', '--weights', str(weights), '--data', str(root / 'pairs'),
                  '--bag', str(root / 'bag'), '--out', str(root / 'x.calib.yaml')]) == 1
    assert '--bag needs --db' in capsys.readouterr().err
    # network weights are calibrated on pairs: without --data, a one-line refusal
    assert rewag(['calibrate', '--weights', str(weights), '--out',
                  str(root / 'x.calib.yaml')]) == 1
    assert '--data: give VIGOR-layout pairs' in capsys.readouterr().err
    assert not (root / 'x.calib.yaml').exists()
