"""`rewag eval` on a robot-style bag: GPS ground truth, topic flags, JPEG + lens, same drive."""

import json

import numpy as np
import pytest

from rewag_ros.base.frames import wrap_angle
from rewag_ros.base.geodesy import LocalTangentPlane
from rewag_ros.base.paths import default_paths
from rewag_ros.cli.main import main as rewag
from rewag_ros.evaluation.bag_eval import EvalConfig
from rewag_ros.evaluation.bag_inputs import BagInputs
from rewag_ros.io.bag_reader import read_drive
from rewag_ros.io.bag_writer import DriveBagWriter
from rewag_ros.model.config import ModelConfig
from rewag_ros.model.preprocess import ground_crop_uint8
from rewag_ros.sim.drive import DriveConfig
from rewag_ros.sim.drive import main as drive_main
from rewag_ros.sim.world import World

FINAL_ERROR_BOUND_M = 30.0          # as test_eval's held-out drive
DECLINATION = 0.05                  # the robot style's default magnetometer declination
ROBOT = ['--heading-source', 'magnetometer', '--declination-rad', str(DECLINATION)]


@pytest.fixture(scope='module')
def scene(tmp_path_factory):
    """Build a held-out world, its DB (shipped weights) and one drive recorded raw and robot."""
    root = tmp_path_factory.mktemp('eval_robot')
    weights = default_paths()['model']
    World.procedural(seed=7777, size_km=0.6).save(root / 'world')
    for style in ('raw', 'robot'):
        drive_main(DriveConfig(seed=77, length_m=400.0, contact_sheet=False, style=style),
                   root / 'world', root / style)
    assert rewag(['db', 'build', '--weights', str(weights), '--world', str(root / 'world'),
                  '--out', str(root / 'db')]) == 0
    return root, weights


def _eval(root, weights, bag, out, *extra):
    return rewag(['eval', '--db', str(root / 'db'), '--weights', str(weights), '--bag',
                  str(root / bag), '--particles', '10000', '--init-offset-m', '200',
                  '--init-std-m', '150', '--seed', '0', '--out', str(out), *extra])


def test_robot_bag_localizes_like_the_raw_bag(scene, tmp_path):
    root, weights = scene
    assert _eval(root, weights, 'raw', tmp_path / 'raw', '--no-plots') == 0
    assert _eval(root, weights, 'robot', tmp_path / 'robot', '--no-plots',
                 '--gt-topic', '/ground_truth/pose', *ROBOT) == 0
    raw = json.loads((tmp_path / 'raw' / 'metrics.json').read_text())
    rob = json.loads((tmp_path / 'robot' / 'metrics.json').read_text())
    assert rob['inputs']['camera']['yaw_rad'] == pytest.approx(0.05)   # from /tf_static
    assert rob['inputs']['camera']['distortion_model'] == 'plumb_bob'
    assert rob['steps'] == raw['steps'] and rob['localized'] and raw['localized']
    assert rob['final_error_m'] < FINAL_ERROR_BOUND_M
    tail_raw, tail_rob = (np.mean(m['error_m'][-10:]) for m in (raw, rob))
    assert tail_rob < 1.5 * tail_raw + 1.0, (tail_raw, tail_rob)


def test_gps_ground_truth_scores_the_run(scene, tmp_path):
    root, weights = scene
    out = tmp_path / 'gps'
    assert _eval(root, weights, 'robot', out, '--gt-topic', '/gps/fix', *ROBOT) == 0
    m = json.loads((out / 'metrics.json').read_text())
    gt = m['inputs']['ground_truth']
    assert gt['topic'] == '/gps/fix' and gt['type'] == 'sensor_msgs/msg/NavSatFix'
    # Independently: the fixes in the DB's ENU frame, interpolated at each update's stamp.
    bag = read_drive(root / 'robot', load_images=False)
    meta = (root / 'db' / 'db.yaml').read_text()
    assert '47.3769' in meta
    e, n, _ = LocalTangentPlane(47.3769, 8.5417).to_enu(bag.fix_llh[:, 0], bag.fix_llh[:, 1])
    t = np.asarray(m['update_t'])
    gps = np.column_stack([np.interp(t, bag.fix_t, e), np.interp(t, bag.fix_t, n)])
    err = np.hypot(*(np.asarray(m['estimate_xy']) - gps).T)
    np.testing.assert_allclose(m['error_m'], err, atol=1e-6)
    truth = bag.gt_at(t)[:, :2]
    assert not np.allclose(gps, truth, atol=0.1)                  # GPS is noisy ...
    assert np.hypot(*(gps - truth).T).max() < 15.0                # ... by a few metres
    for name in ('trajectory', 'error', 'spread', 'particles'):
        assert (out / f'{name}.png').read_bytes()[:4] == b'\x89PNG'
    # The same run with every topic named explicitly gives the same numbers.
    named = tmp_path / 'named'
    assert _eval(root, weights, 'robot', named, '--no-plots', '--gt-topic', '/gps/fix', *ROBOT,
                 '--image-topic', '/front_camera/image_raw/compressed',
                 '--camera-info-topic', '/front_camera/camera_info',
                 '--odom-topic', '/wheel/odometry', '--heading-topic', '/imu/mag',
                 '--max-updates', '5') == 0
    m5 = json.loads((named / 'metrics.json').read_text())
    assert m5['error_m'] == m['error_m'][:5]


def test_wrong_topics_are_refused_with_the_reason(scene, tmp_path, capsys):
    root, weights = scene
    assert _eval(root, weights, 'robot', tmp_path / 'a', '--gt-topic', '/imu/data', *ROBOT) == 1
    assert 'must be geometry_msgs/msg/PoseStamped or sensor_msgs/msg/NavSatFix' in \
        capsys.readouterr().err
    assert _eval(root, weights, 'robot', tmp_path / 'b') == 1      # compass: not in the bag
    assert 'magnetometer' in capsys.readouterr().err
    assert _eval(root, weights, 'robot', tmp_path / 'c', *ROBOT, '--odom-topic', '/odom') == 1
    assert 'no topic /odom' in capsys.readouterr().err


def test_robot_frames_reach_the_network_as_the_camera_saw_them(scene):
    """Undistorted into the crop; the filter tracks the camera (yaw + its /tf_static mount)."""
    root, _ = scene
    world = World.load(root / 'world')
    mc = ModelConfig()
    bag = read_drive(root / 'robot', load_images=False)
    cfg = EvalConfig(heading_source='magnetometer', declination_rad=DECLINATION)
    inputs = BagInputs(root / 'robot', cfg, (47.3769, 8.5417), mc)
    assert inputs.camera_yaw == pytest.approx(0.05)
    np.testing.assert_allclose(inputs.odom_pose[:, 2], bag.odom_pose[:, 2] + 0.05)
    np.testing.assert_allclose(wrap_angle(inputs.heading_yaw - 0.05 - bag.imu_yaw), 0.0,
                               atol=1e-9)
    cam = world.camera_cfg
    diffs: dict[float, list] = {0.05: [], 0.0: []}
    for k, (t, crop, K) in enumerate(inputs.frames()):
        if k % 10:
            continue
        assert crop.shape == (mc.ground_h, mc.ground_w, 3)
        x, y, yaw = bag.gt_at(t)[0]
        got = ground_crop_uint8(crop, K, mc).astype(float)
        for mount, d in diffs.items():
            want = world.render_ground(x, y, yaw + mount, cam)
            d.append(np.abs(got - ground_crop_uint8(want, world.camera_matrix(cam), mc)).mean())
    assert np.mean(diffs[0.05]) < 8.0, diffs
    assert np.mean(diffs[0.0]) > 1.5 * np.mean(diffs[0.05]), diffs


def test_corrupt_jpeg_frames_are_skipped_and_counted(tmp_path):
    from rewag_ros.io.camera_model import encode_image
    path = tmp_path / 'bag'
    K = np.array([[16.0, 0, 15.5], [0, 16.0, 11.5], [0, 0, 1]])
    with DriveBagWriter(path, style='robot') as bag:
        for k, t in enumerate(range(10 ** 9, 4 * 10 ** 9, 10 ** 9)):
            bag.write_camera_info(t, K, 32, 24, np.array([-0.1, 0.01, 0, 0, 0]))
            img = np.full((24, 32, 3), 40 * k, np.uint8)
            data = encode_image(img)
            if k == 1:
                data = data[:len(data) // 2]                       # truncated JPEG
            msg = bag.ts.types['sensor_msgs/msg/CompressedImage'](
                header=bag._header(t, 'front_camera'), format='jpeg',
                data=np.frombuffer(data, np.uint8))
            bag._write('image', t, msg)
            bag.write_odom(t, np.array([k, 0.0, 0.0]), np.eye(3), np.zeros(3), np.eye(3))
            bag.write_imu(t, 0.0, 1e-3)
            bag.write_magnetic_field(t, np.array([0.0, 2e-5, -4e-5]), 1e-12)
            bag.write_ground_truth(t, k, 0.0, 0.0)
    inputs = BagInputs(path, EvalConfig(heading_source='magnetometer'), None, ModelConfig())
    got = list(inputs.frames())
    assert [round(t) for t, _, _ in got] == [1, 3]
    assert len(inputs.rejected_frames) == 1 and 'JPEG' in inputs.rejected_frames[0][1]
    assert inputs.summary()['rejected_frames'] == 1
    assert np.allclose(inputs.heading_yaw, 0.0)       # magnetic north on the left: facing east
