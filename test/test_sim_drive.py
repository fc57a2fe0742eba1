"""`rewag_ros.sim.drive.main` on a real procedural World: on-road route, frames, determinism."""

import hashlib

import numpy as np
import pytest

from rewag_ros.base.config import to_dict
from rewag_ros.cli.main import main as cli_main
from rewag_ros.io.bag_reader import read_drive
from rewag_ros.sim import materials as M
from rewag_ros.sim.drive import CONTACT_SHEET_NAME, DriveConfig, main
from rewag_ros.sim.world import World

ON_ROAD = [M.ROAD, M.ROAD_MAIN, M.MARK_WHITE, M.MARK_YELLOW]


@pytest.fixture(scope='module')
def world_dir(tmp_path_factory):
    """Save a 1 km x 1 km procedural world to disk."""
    return World.procedural(seed=2, size_km=1.0).save(tmp_path_factory.mktemp('world') / 'w')


@pytest.fixture(scope='module')
def drive(world_dir, tmp_path_factory):
    """Drive 120 m through it (13 frames) and write the contact sheet."""
    out = tmp_path_factory.mktemp('drive') / 'bag'
    return main(DriveConfig(seed=5, length_m=120.0), world_dir, out)


def test_drive_bag_shows_the_world_at_the_true_pose(world_dir, drive):
    world = World.load(world_dir)
    bag = read_drive(drive)
    cam = world.camera_cfg
    assert bag.frames.shape == (13, cam.height, cam.width, 3)
    assert np.allclose(bag.K, world.camera_matrix())
    idx = np.searchsorted(bag.gt_t, bag.frame_t)
    assert np.array_equal(bag.gt_t[idx], bag.frame_t)  # ground truth exactly at each frame
    for k in (0, 7):  # (yaw went through a quaternion: allow a rare flipped edge pixel)
        again = world.render_ground(*bag.gt_pose[idx[k]], key=k)
        assert np.mean(bag.frames[k] != again) < 1e-3
    x, y, yaw = bag.gt_pose[idx[0]]
    assert np.mean(bag.frames[0] != world.render_ground(x, y, yaw + 0.3, key=0)) > 0.05
    # The robot drives on the road surface and never inside a raised object.
    h, mat = world.surface(bag.gt_pose[:, :2])
    assert np.isin(mat, ON_ROAD).mean() > 0.95
    assert M.RAISED[mat].mean() < 0.02 and np.median(h) < 0.1
    # Georeferenced with the World's origin; sidecar has world + drive config.
    e, n, _ = world.ltp.to_enu(bag.fix_llh[:, 0], bag.fix_llh[:, 1], bag.fix_llh[:, 2])
    assert np.allclose(np.column_stack([e, n]), bag.gt_pose[:, :2], atol=1e-3)
    assert bag.config['geo_origin'] == list(world.geo_origin)
    assert bag.config['world']['config'] == to_dict(world.cfg)
    assert bag.config['world_dir'] == str(world_dir.resolve())
    assert bag.config['camera_config'] == to_dict(cam)
    assert (drive / CONTACT_SHEET_NAME).stat().st_size > 50_000


def test_same_seed_same_bytes_with_a_real_world(world_dir, drive, tmp_path):
    again = main(DriveConfig(seed=5, length_m=120.0), world_dir, tmp_path / 'bag')
    for name in ('bag.mcap', 'metadata.yaml', 'rewag_drive.yaml', CONTACT_SHEET_NAME):
        assert hashlib.sha256((drive / name).read_bytes()).digest() == \
            hashlib.sha256((again / name).read_bytes()).digest(), name


def test_cli_sim_drive_writes_a_sqlite3_bag(world_dir, tmp_path):
    out = tmp_path / 'cli_bag'
    rc = cli_main(['sim', 'drive', '--world', str(world_dir), '--seed', '9', '--length-m', '30',
                   '--storage', 'sqlite3', '--out', str(out)])
    assert rc == 0
    bag = read_drive(out)
    assert len(bag.frame_t) == 4 and (out / 'cli_bag.db3').is_file()
    assert bag.config['drive']['seed'] == 9 and bag.config['drive']['storage'] == 'sqlite3'
    assert cli_main(['sim', 'drive', '--world', str(world_dir), '--out', str(out)]) == 1  # exists
