"""
End to end: bag_player plays a simulated drive into a running geolocalizer (2 processes).

The node runs the shipped weights on the bundled demo tile DB and starts 150 m from the truth
(a Gaussian of 100 m std): odometry alone keeps the estimate about that far off (134-148 m in
`rewag eval` with a flat likelihood, ``--measurement-sigma 10``), so the bound below holds only
if the satellite measurement localises the robot (3-5 m offline). The second test runs the
shipped warp field through a field map of the area around the drive (1.4 m measured).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from rclpy.qos import qos_profile_sensor_data
from ros_helpers import (
    Proc,
    console,
    diag_values,
    geolocalizer_session,
)
from sensor_msgs.msg import NavSatFix

from rewag_ros.evaluation.bag_eval import init_mean
from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes.geolocalizer import POSE_QOS

FINAL_ERROR_M = 40.0   # stated bound after 300 m; the start is 150 m off (see the docstring)
START_OFFSET_M, START_STD_M = 150.0, 100.0


@pytest.fixture(scope='module')
def drive_assets(tmp_path_factory):
    """Return the shipped weights, the demo DB they embedded, a 300 m drive in the demo world."""
    from rewag_ros.base.paths import default_paths
    from rewag_ros.maps.tile_db import TileDatabase
    from rewag_ros.model import load_model
    from rewag_ros.sim.drive import DriveConfig
    from rewag_ros.sim.drive import main as drive_main

    paths = default_paths()
    weights, db = paths['model'], paths['demo_db']
    TileDatabase.open(db, model=load_model(weights))      # the DB matches the weights
    root = tmp_path_factory.mktemp('e2e')
    bag = drive_main(DriveConfig(seed=5, length_m=300.0, contact_sheet=False),
                     paths['demo_world'], root / 'drive')
    return weights, db, Path(bag)


def _play_to_the_last_pose(lis, node, bag_dir, last_frame: float, domain, tmp_path,
                           heading_topic: str = '/compass/bearing_deg') -> None:
    """Play the bag at rate 2 into the node; return when its pose of the last frame arrived."""
    # every topic the test counts must be matched before the first message: a volatile
    # publisher's messages before the match are lost
    waits = [a for t in ('/camera/image_raw', '/odom', heading_topic) for a in ('--wait-for', t)]
    player = Proc(console('bag_player') + [str(bag_dir), '--rate', '2'] + waits,
                  domain, tmp_path / 'player.log')
    try:
        assert lis.spin_until(lambda: player.p.poll() is not None, 90), player.output()
        assert player.p.returncode == 0, player.output()
        assert lis.spin_until(lambda: lis.got['/geolocalizer/pose'] and abs(cv.stamp_to_sec(
            lis.got['/geolocalizer/pose'][-1][1].header.stamp) - last_frame) < 1e-6, 15), \
            node.output()
    finally:
        player.stop()


# Multi-process DDS timing on a shared 2-core CPU: one rerun absorbs a scheduling hiccup.
@pytest.mark.flaky(reruns=2)
def test_bag_player_into_geolocalizer(tmp_path, request, drive_assets):
    """Poses, particles, fixes and diagnostics arrive; the final pose is near the truth."""
    from rewag_ros.io.bag_reader import read_drive

    weights, db, bag_dir = drive_assets
    bag = read_drive(bag_dir, load_images=False)
    start = init_mean(bag.gt_pose[0, :2], START_OFFSET_M, seed=0)
    params = {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 3000,
        'localizer.init_mode': 'gaussian', 'localizer.init_mean': [float(v) for v in start],
        'localizer.init_std_m': START_STD_M, 'max_published_particles': 200,
        'particle_cloud_type': 'pose_array',   # test_node_tf checks the nav2 ParticleCloud
        'heading_source': 'imu',           # the other node tests use the compass
        'diagnostics_period_s': 0.5}
    with geolocalizer_session(tmp_path, params) as (domain, lis, node):
        lis.subscribe(DiagnosticArray, '/diagnostics')
        lis.subscribe(PoseWithCovarianceStamped, '/geolocalizer/pose', POSE_QOS)
        lis.subscribe(PoseArray, '/geolocalizer/particles', qos_profile_sensor_data)
        lis.subscribe(NavSatFix, '/geolocalizer/fix')
        assert lis.spin_until(lambda: diag_values(lis).get('state') == 'active', 30), \
            node.output()
        _play_to_the_last_pose(lis, node, bag_dir, float(bag.frame_t[-1]), domain, tmp_path,
                               heading_topic='/imu/data')
        lis.spin_for(1.0)
        d = diag_values(lis)
    poses = [m for _, m in lis.got['/geolocalizer/pose']]
    # newest-only: a loaded CPU may supersede a few; the first has no heading yet
    assert len(poses) >= 0.9 * len(bag.frame_t), d
    t = cv.stamp_to_sec(poses[-1].header.stamp)
    mean, _cov = cv.pose_covariance_from_msg(poses[-1])
    truth = bag.gt_at([t])[0]
    err = float(np.hypot(*(mean[:2] - truth[:2])))
    print(f'e2e: {len(poses)} poses for {len(bag.frame_t)} frames, final error {err:.1f} m')
    assert err < FINAL_ERROR_M, (mean, truth)
    assert abs(np.angle(np.exp(1j * (mean[2] - truth[2])))) < 0.2     # IMU heading
    assert lis.got['/geolocalizer/particles'] and lis.got['/geolocalizer/fix']
    assert len(lis.got['/geolocalizer/particles'][-1][1].poses) == 200
    fix = lis.got['/geolocalizer/fix'][-1][1]
    lat0, lon0 = bag.config['geo_origin']
    assert abs(fix.latitude - lat0) < 0.01 and abs(fix.longitude - lon0) < 0.01
    assert int(d['frames_used']) == len(poses)
    assert float(d['latency_max_s']) < 5.0
    assert int(d['received.odom']) == len(bag.odom_t)
    assert int(d['received.imu']) == len(bag.imu_t) and 'received.compass' not in d


@pytest.mark.flaky(reruns=2)
def test_geolocalizer_with_warp_field_weights_localizes_through_the_field_map(
        tmp_path, drive_assets):
    """The node given the shipped warp field and a DB with its field map: same topics, near."""
    from rewag_ros.base.paths import default_paths
    from rewag_ros.cli.main import main as rewag
    from rewag_ros.io.bag_reader import read_drive

    weights, _, bag_dir = drive_assets
    bag = read_drive(bag_dir, load_images=False)
    world = str(default_paths()['demo_world'])
    field = str(Path(weights).with_name('warp_field_default.safetensors'))
    lo, hi = bag.gt_pose[:, :2].min(0) - 150.0, bag.gt_pose[:, :2].max(0) + 150.0
    db = str(tmp_path / 'db')
    assert rewag(['db', 'build', '--weights', str(weights), '--world', world, '--bounds',
                  *map(str, (*lo, *hi)), '--out', db]) == 0
    assert rewag(['db', 'field', '--weights', field, '--db', db, '--world', world]) == 0
    start = init_mean(bag.gt_pose[0, :2], START_OFFSET_M, seed=0)
    params = {
        'weights_path': field, 'db_path': db, 'localizer.particles': 3000,
        'localizer.init_mode': 'gaussian', 'localizer.init_mean': [float(v) for v in start],
        'localizer.init_std_m': START_STD_M, 'diagnostics_period_s': 0.5}
    with geolocalizer_session(tmp_path, params) as (domain, lis, node):
        lis.subscribe(DiagnosticArray, '/diagnostics')
        lis.subscribe(PoseWithCovarianceStamped, '/geolocalizer/pose', POSE_QOS)
        assert lis.spin_until(lambda: diag_values(lis).get('state') == 'active', 60), \
            node.output()
        _play_to_the_last_pose(lis, node, bag_dir, float(bag.frame_t[-1]), domain, tmp_path)
        lis.spin_for(1.0)
        d = diag_values(lis)      # frames used / superseded, latency: said when it fails
    poses = [m for _, m in lis.got['/geolocalizer/pose']]
    assert len(poses) >= 0.9 * len(bag.frame_t), d
    mean, _cov = cv.pose_covariance_from_msg(poses[-1])
    truth = bag.gt_at([cv.stamp_to_sec(poses[-1].header.stamp)])[0]
    err = float(np.hypot(*(mean[:2] - truth[:2])))
    print(f'e2e field: {len(poses)} poses for {len(bag.frame_t)} frames, final error {err:.1f} m')
    # the default mode check ran on some updates (the cloud starts with several places)
    assert int(d['mode_checks']) > 0 and int(d['mode_check_places']) in (0, 2, 3, 4), d
    assert err < FINAL_ERROR_M, (mean, truth, d)
