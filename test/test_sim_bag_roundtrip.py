"""Drive bags: exact topics/types/frames, message contents, reader round trip, determinism."""

import hashlib

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader
from sim_drive_helpers import (
    GEO_ORIGIN,
    IMAGE_H,
    IMAGE_W,
    K_TEST,
    pose_render,
    write_test_drive,
)

from rewag_ros.base.config import from_dict
from rewag_ros.base.errors import BagError
from rewag_ros.base.frames import (
    bearing_deg_to_yaw,
    quaternion_to_yaw,
    rotation_2d,
    wrap_angle,
)
from rewag_ros.base.geodesy import LocalTangentPlane
from rewag_ros.io.bag_reader import iter_frames, read_drive
from rewag_ros.io.bag_writer import TOPICS, typestore
from rewag_ros.sim.drive import DriveConfig

EXPECTED_TOPICS = {
    '/camera/image_raw': 'sensor_msgs/msg/Image',
    '/camera/camera_info': 'sensor_msgs/msg/CameraInfo',
    '/odom': 'nav_msgs/msg/Odometry',
    '/imu/data': 'sensor_msgs/msg/Imu',
    '/compass/bearing_deg': 'std_msgs/msg/Float64',
    '/ground_truth/pose': 'geometry_msgs/msg/PoseStamped',
    '/ground_truth/fix': 'sensor_msgs/msg/NavSatFix',
}


@pytest.fixture(scope='module')
def drive(tmp_path_factory):
    """One small mcap drive shared by the read-only tests."""
    return write_test_drive(tmp_path_factory.mktemp('bag') / 'drive')


def _first_messages(path):
    ts = typestore()
    out = {}
    with Reader(path) as reader:
        for conn, t_ns, raw in reader.messages():
            if conn.topic not in out:
                out[conn.topic] = (t_ns, ts.deserialize_cdr(raw, conn.msgtype))
    return out


def test_bag_has_exactly_the_issue_topics_types_and_version(drive):
    assert TOPICS == EXPECTED_TOPICS
    meta = yaml.safe_load((drive.path / 'metadata.yaml').read_text())
    meta = meta['rosbag2_bagfile_information']
    assert meta['version'] == 9
    assert meta['storage_identifier'] == 'mcap'
    stored = {t['topic_metadata']['name']: t['topic_metadata']['type']
              for t in meta['topics_with_message_count']}
    assert stored == EXPECTED_TOPICS
    assert 'rewag_drive' in meta['custom_data']


def test_message_fields_follow_ros_conventions(drive):
    msgs = _first_messages(drive.path)
    t_img, img = msgs['/camera/image_raw']
    assert (img.encoding, img.width, img.height, img.step) == ('rgb8', IMAGE_W, IMAGE_H,
                                                               3 * IMAGE_W)
    assert img.header.frame_id == 'camera'
    assert t_img == img.header.stamp.sec * 10 ** 9 + img.header.stamp.nanosec
    _, info = msgs['/camera/camera_info']
    assert info.header.frame_id == 'camera' and info.distortion_model == 'plumb_bob'
    assert np.allclose(info.k.reshape(3, 3), K_TEST) and np.allclose(info.d, 0.0)
    assert np.allclose(info.p.reshape(3, 4)[:, :3], K_TEST)
    assert np.allclose(info.r.reshape(3, 3), np.eye(3))
    _, odom = msgs['/odom']
    assert odom.header.frame_id == 'odom' and odom.child_frame_id == 'base_link'
    assert odom.pose.covariance.shape == (36,) and odom.twist.covariance.shape == (36,)
    _, imu = msgs['/imu/data']
    assert imu.angular_velocity_covariance[0] == -1.0
    assert imu.linear_acceleration_covariance[0] == -1.0
    assert imu.orientation_covariance[8] == pytest.approx((0.01 * 2 * np.pi) ** 2)
    _, pose = msgs['/ground_truth/pose']
    assert pose.header.frame_id == 'map'
    _, fix = msgs['/ground_truth/fix']
    assert fix.status.status == 0  # STATUS_FIX


def test_reader_round_trip_matches_the_simulation(drive):
    bag = read_drive(drive.path)
    cfg = drive.cfg
    n = len(bag.frame_t)
    assert n == int(cfg.length_m // cfg.frame_spacing_m) + 1
    assert bag.frames.shape == (n, IMAGE_H, IMAGE_W, 3) and bag.frames.dtype == np.uint8
    assert bag.image_size == (IMAGE_W, IMAGE_H) and np.allclose(bag.K, K_TEST)
    assert bag.frame_ids['/odom child'] == 'base_link'
    # Each frame shows the ground-truth pose at its stamp (renderer encodes the pose).
    for k in (0, n // 2, n - 1):
        x, y, yaw = bag.gt_at(bag.frame_t[k])[0]
        assert np.array_equal(bag.frames[k], pose_render(x, y, yaw))
    # Frames every frame_spacing_m along the path (chord <= arc), each with a synced sample.
    gt_f = bag.gt_at(bag.frame_t)
    chord = np.linalg.norm(np.diff(gt_f[:, :2], axis=0), axis=1)
    assert np.all(chord <= cfg.frame_spacing_m + 1e-6) and np.median(chord) > 9.9
    assert np.all(np.isin(bag.frame_t, bag.odom_t)) and np.all(np.isin(bag.frame_t, bag.gt_t))
    # Fixed rate between frames; all sensor topics share stamps; 5-10 m/s.
    dt = np.diff(bag.odom_t)
    assert dt.max() <= 1.0 / cfg.rate_hz + 1e-6
    assert np.array_equal(bag.odom_t, bag.imu_t) and np.array_equal(bag.odom_t, bag.compass_t)
    speed = np.linalg.norm(np.diff(bag.gt_pose[:, :2], axis=0), axis=1) / dt
    assert 4.9 < np.median(speed) <= 8.0 + 1e-6
    # Odometry starts at the identity and follows the truth (in the start frame) within noise.
    assert np.allclose(bag.odom_pose[0], 0.0)
    rel = np.einsum('ij,kj->ki', rotation_2d(-bag.gt_pose[0, 2]),
                    bag.gt_pose[:, :2] - bag.gt_pose[0, :2])
    err = np.linalg.norm(bag.odom_pose[:, :2] - rel, axis=1)
    sigma = np.sqrt(bag.odom_pose_cov[:, 0, 0] + bag.odom_pose_cov[:, 1, 1])
    assert err[-1] < 5 * sigma[-1] and sigma[-1] > 0
    # Compass and IMU carry the same noisy heading; the noise is ~3.6 deg.
    yaw_c = bearing_deg_to_yaw(bag.compass_bearing_deg)
    assert np.allclose(wrap_angle(yaw_c - bag.imu_yaw), 0.0, atol=1e-6)
    herr = wrap_angle(bag.imu_yaw - bag.gt_pose[:, 2])
    assert 0.5 < herr.std() / (0.01 * 2 * np.pi) < 1.5
    # NavSatFix is the geodetic ground truth.
    ltp = LocalTangentPlane(*GEO_ORIGIN)
    e, nn, _ = ltp.to_enu(bag.fix_llh[:, 0], bag.fix_llh[:, 1], bag.fix_llh[:, 2])
    assert np.allclose(np.column_stack([e, nn]), bag.gt_pose[:, :2], atol=1e-3)
    # Sidecar: the resolved drive config, seed, geo origin, world config.
    assert from_dict(DriveConfig, bag.config['drive']) == cfg
    assert bag.config['seed'] == cfg.seed and bag.config['geo_origin'] == list(GEO_ORIGIN)
    assert bag.config['world'] == {'kind': 'test-grid'}
    assert np.allclose(bag.config['route']['start_pose_map'], bag.gt_pose[0])


def test_iter_frames_streams_the_same_images(drive):
    bag = read_drive(drive.path)
    streamed = list(iter_frames(drive.path))
    assert len(streamed) == len(bag.frame_t)
    assert np.allclose(streamed[0][2], K_TEST)  # camera_info precedes its image
    t, img, K = streamed[3]
    assert t == bag.frame_t[3] and np.array_equal(img, bag.frames[3]) and np.allclose(K, K_TEST)
    noimg = read_drive(drive.path, load_images=False)
    assert noimg.frames is None and np.array_equal(noimg.frame_t, bag.frame_t)


def test_ground_truth_orientation_is_enu_yaw(drive):
    msgs = _first_messages(drive.path)
    _, pose = msgs['/ground_truth/pose']
    q = pose.pose.orientation
    bag = read_drive(drive.path, load_images=False)
    assert quaternion_to_yaw(q.x, q.y, q.z, q.w) == pytest.approx(bag.gt_pose[0, 2])


def _digest(path):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(path.iterdir())}


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_same_seed_gives_byte_identical_bags(tmp_path, storage):
    a = write_test_drive(tmp_path / 'a' / 'drive', seed=11, length_m=120.0, storage=storage)
    b = write_test_drive(tmp_path / 'b' / 'drive', seed=11, length_m=120.0, storage=storage)
    c = write_test_drive(tmp_path / 'c' / 'drive', seed=12, length_m=120.0, storage=storage)
    da, db, dc = _digest(a.path), _digest(b.path), _digest(c.path)
    assert len(da) == 3  # storage file, metadata.yaml, rewag_drive.yaml
    assert da == db
    assert da != dc
    meta = yaml.safe_load((a.path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['storage_identifier'] == storage
    assert len(read_drive(a.path, load_images=False).frame_t) == 13


def test_config_falls_back_to_custom_data(tmp_path):
    d = write_test_drive(tmp_path / 'drive', length_m=50.0)
    with_sidecar = read_drive(d.path, load_images=False).config
    (d.path / 'rewag_drive.yaml').unlink()
    assert read_drive(d.path, load_images=False).config == with_sidecar


def test_existing_output_and_unknown_storage_are_refused(tmp_path):
    (tmp_path / 'x').mkdir()
    with pytest.raises(BagError, match='exists'):
        write_test_drive(tmp_path / 'x')
    with pytest.raises(Exception, match='storage'):
        write_test_drive(tmp_path / 'y', storage='rosbag1')
    with pytest.raises(BagError, match='metadata'):
        read_drive(tmp_path / 'x')
