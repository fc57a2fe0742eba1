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


def pytest_configure(config):
    """Register the markers colcon test selects on."""
    config.addinivalue_line('markers', 'linter: code style checks (ament flake8/pep257)')
    config.addinivalue_line('markers', 'install: checks on the colcon install space')
    config.addinivalue_line('markers', 'flake8: ament flake8')
    config.addinivalue_line('markers', 'pep257: ament pep257')
    config.addinivalue_line('markers', 'flaky: rerun a timing-sensitive multi-process test')


@pytest.fixture(autouse=True)
def _free_dds_domains():
    """Give back the ROS domain ids a test leased (`ros_helpers.private_domain`)."""
    yield
    helpers = sys.modules.get('ros_helpers')
    if helpers is not None:
        helpers.release_domains()
