"""End to end: bag_player plays a simulated drive into a running geolocalizer (2 processes)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from rclpy.qos import qos_profile_sensor_data
from ros_helpers import (
    Listener,
    Proc,
    console,
    diag_values,
    private_domain,
    start_geolocalizer,
)
from sensor_msgs.msg import NavSatFix

from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes.geolocalizer import POSE_QOS

FINAL_ERROR_M = 40.0   # stated bound: Gaussian init (std 15 m, 10 m off), 200 m of 2 % odometry


@pytest.fixture(scope='module')
def drive_assets(tmp_path_factory):
    """Build a 0.3 km procedural world, its tile DB (random-init tiny model), a 200 m drive."""
    from rewag_ros.maps.tile_db_builder import DbBuildConfig
    from rewag_ros.maps.tile_db_builder import build as build_db
    from rewag_ros.model import build_model, save_model
    from rewag_ros.sim.drive import DriveConfig
    from rewag_ros.sim.drive import main as drive_main
    from rewag_ros.sim.world import World

    root = tmp_path_factory.mktemp('e2e')
    world = World.procedural(seed=3, size_km=0.3)
    world.save(root / 'world')
    model = build_model({'backbone': 'tiny'}, seed=0)
    weights = save_model(model, root / 'tiny.safetensors')
    build_db(world, model, root / 'db', DbBuildConfig(show_progress=False),
             weights_path=weights)
    bag = drive_main(DriveConfig(seed=5, length_m=200.0, contact_sheet=False), root / 'world',
                     root / 'drive')
    return weights, root / 'db', Path(bag)


# Multi-process DDS timing on a shared 2-core CPU: one rerun absorbs a scheduling hiccup.
@pytest.mark.flaky(reruns=2)
def test_bag_player_into_geolocalizer(tmp_path, request, drive_assets):
    """Poses, particles, fixes and diagnostics arrive; the final pose is near the truth."""
    from rewag_ros.io.bag_reader import read_drive

    weights, db, bag_dir = drive_assets
    bag = read_drive(bag_dir, load_images=False)
    start = bag.gt_pose[0, :2] + np.array([10.0, 0.0])
    domain = private_domain()
    lis = Listener(domain)
    node = start_geolocalizer(domain, tmp_path, {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 3000,
        'localizer.init_mode': 'gaussian', 'localizer.init_mean': [float(v) for v in start],
        'localizer.init_std_m': 15.0, 'max_published_particles': 200,
        'particle_cloud_type': 'pose_array',   # test_node_tf checks the nav2 ParticleCloud
        'heading_source': 'imu',           # the other node tests use the compass
        'diagnostics_period_s': 0.5})
    player = None
    try:
        lis.subscribe(DiagnosticArray, '/diagnostics')
        lis.subscribe(PoseWithCovarianceStamped, '/geolocalizer/pose', POSE_QOS)
        lis.subscribe(PoseArray, '/geolocalizer/particles', qos_profile_sensor_data)
        lis.subscribe(NavSatFix, '/geolocalizer/fix')
        assert lis.spin_until(lambda: diag_values(lis).get('state') == 'active', 30), \
            node.output()
        player = Proc(console('bag_player') + [str(bag_dir), '--rate', '2', '--wait-for',
                                               '/camera/image_raw', '--wait-for', '/odom'],
                      domain, tmp_path / 'player.log')
        last_frame = float(bag.frame_t[-1])
        assert lis.spin_until(lambda: player.p.poll() is not None, 90), player.output()
        assert player.p.returncode == 0, player.output()
        assert lis.spin_until(lambda: lis.got['/geolocalizer/pose'] and abs(cv.stamp_to_sec(
            lis.got['/geolocalizer/pose'][-1][1].header.stamp) - last_frame) < 1e-6, 15), \
            node.output()
        lis.spin_for(1.0)
        d = diag_values(lis)
    finally:
        if player is not None:
            player.stop()
        code = node.stop()
        lis.close()
    assert code == 0 and 'Traceback' not in node.output(), node.output()
    poses = [m for _, m in lis.got['/geolocalizer/pose']]
    assert len(poses) >= 0.5 * len(bag.frame_t)   # newest-only: a loaded CPU may skip some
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
