"""Test-wide environment: DDS stays on loopback, plots render headless, ament finds the venv."""

import os
import sys
from pathlib import Path

import pytest

# Set before anything imports rclpy: DDS discovery must never leave this machine.
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.setdefault('MPLBACKEND', 'Agg')
_prefix = str(Path(sys.prefix))
if _prefix not in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
    os.environ['AMENT_PREFIX_PATH'] = os.pathsep.join(
        p for p in (_prefix, os.environ.get('AMENT_PREFIX_PATH', '')) if p)

REPO_ROOT = Path(__file__).resolve().parents[1]

# Tests of the full suite only (`make test`): live multi-process node runs, simulated worlds and
# drives, training, end-to-end evaluations. `make test-fast` runs every other test (the unit
# tests, well under 2 min) with -m "not full and not linter and not install".
FULL_ONLY = frozenset({
    'test_bag_player.py', 'test_calibrate_cli.py', 'test_dds_loopback.py',
    'test_drivable_osm.py', 'test_eval.py', 'test_eval_robot.py', 'test_filter_benchmark.py',
    'test_model_shipped.py', 'test_model_sim_geometry.py', 'test_node.py', 'test_node_burst.py',
    'test_node_e2e.py', 'test_node_fuzz.py', 'test_node_odometry_gate.py',
    'test_node_robot_inputs.py', 'test_node_tf.py',
    'test_train.py', 'test_train_ddp.py',
    'test_ideal_posterior.py::test_eval_ideal_posterior_with_the_shipped_model',
    'test_train_heads.py::test_frozen_backbone_training_resume_and_cache',
    'test_pair_tour.py::test_eval_tour_localizes_on_the_photos_and_not_on_the_control',
})
FULL_ONLY_PREFIXES = ('test_sim_',)


def pytest_configure(config):
    """Register the markers colcon test selects on."""
    config.addinivalue_line('markers', 'linter: code style checks (ament flake8/pep257)')
    config.addinivalue_line('markers', 'install: checks on the colcon install space')
    config.addinivalue_line('markers', 'flake8: ament flake8')
    config.addinivalue_line('markers', 'pep257: ament pep257')
    config.addinivalue_line('markers', 'flaky: rerun a timing-sensitive multi-process test')
    config.addinivalue_line('markers', 'full: in the full suite only (`make test`, not '
                                       '`make test-fast`)')


def pytest_collection_modifyitems(config, items):
    """Mark the tests of `FULL_ONLY` (files, ``file::test``) and ``test_sim_*`` files full."""
    del config
    for item in items:
        name = item.path.name
        if name in FULL_ONLY or name.startswith(FULL_ONLY_PREFIXES) or \
                f'{name}::{item.originalname}' in FULL_ONLY:
            item.add_marker(pytest.mark.full)


_ABSORBED: list[str] = []     # 'node id: error lines' of failures that a rerun absorbed


def pytest_runtest_logreport(report):
    """Keep the error lines of each failure that a rerun absorbed (printed at the end)."""
    if report.outcome == 'rerun':
        lines = str(report.longrepr).splitlines()
        err = [ln.strip() for ln in lines if ln.startswith('E ')][:6] or lines[-1:]
        _ABSORBED.append(f'{report.nodeid}: ' + ' | '.join(err)[:2000])


def pytest_terminal_summary(terminalreporter):
    """Print the failures behind reruns: the cause of a flaky test must show in CI's log."""
    if _ABSORBED:
        terminalreporter.section('failures absorbed by a rerun')
        for line in _ABSORBED:
            terminalreporter.write_line(line)


@pytest.fixture(scope='module')
def tiny_assets(tmp_path_factory):
    """Random-init tiny model + a 10x10-tile DB (600 m square), built once per test module."""
    from ros_helpers import make_tiny_assets
    return make_tiny_assets(tmp_path_factory.mktemp('tiny_assets'))


@pytest.fixture(autouse=True)
def _free_dds_domains():
    """Give back the ROS domain ids a test leased (`ros_helpers.private_domain`)."""
    yield
    helpers = sys.modules.get('ros_helpers')
    if helpers is not None:
        helpers.release_domains()
