"""Robot-style drive bags: topics, JPEG frames, lens, magnetometer, GPS noise, same drive."""

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader
from sim_drive_helpers import GEO_ORIGIN, pose_render, write_test_drive

from rewag_ros.base.errors import BagError, ConfigError, SimError
from rewag_ros.base.frames import wrap_angle
from rewag_ros.base.geodesy import LocalTangentPlane
from rewag_ros.io.bag_reader import BagTopics, read_drive
from rewag_ros.io.bag_writer import JPEG_FORMAT, ROBOT_TOPICS, typestore
from rewag_ros.io.camera_model import CameraModel
from rewag_ros.io.magnetometer import heading_from_field
from rewag_ros.sim.config import CameraConfig
from rewag_ros.sim.robot_style import (
    DistortingRenderer,
    RobotStyleConfig,
    distorted_intrinsics,
    undistorted_rays,
)
from rewag_ros.sim.sensors import GpsConfig, simulate_gps_error


@pytest.fixture(scope='module')
def pair(tmp_path_factory):
    """Record the same 600 m drive raw and robot-style."""
    root = tmp_path_factory.mktemp('robot')
    raw = write_test_drive(root / 'raw', seed=4, length_m=600.0)
    robot = write_test_drive(root / 'robot', seed=4, length_m=600.0, style='robot')
    return raw, robot


def test_robot_bag_has_the_real_robot_topics(pair):
    _, robot = pair
    meta = yaml.safe_load((robot.path / 'metadata.yaml').read_text())
    info = meta['rosbag2_bagfile_information']
    stored = {t['topic_metadata']['name']: t['topic_metadata']['type']
              for t in info['topics_with_message_count']}
    assert stored == ROBOT_TOPICS
    tf_meta = next(t['topic_metadata'] for t in info['topics_with_message_count']
                   if t['topic_metadata']['name'] == '/tf_static')
    assert tf_meta['offered_qos_profiles'][0]['durability'] == 'transient_local'
    ts = typestore()
    first, order = {}, []
    with Reader(robot.path) as reader:
        for conn, _, raw in reader.messages():
            first.setdefault(conn.topic, ts.deserialize_cdr(raw, conn.msgtype))
            order.append(conn.topic)
    # A frame follows the odometry and heading of its stamp (a camera's latency).
    assert order.index('/imu/mag') < order.index('/front_camera/image_raw/compressed')
    assert order.index('/wheel/odometry') < order.index('/front_camera/camera_info')
    img = first['/front_camera/image_raw/compressed']
    assert img.format == JPEG_FORMAT and bytes(img.data[:2]) == b'\xff\xd8'
    assert img.header.frame_id == 'front_camera'
    cam = first['/front_camera/camera_info']
    assert cam.distortion_model == 'plumb_bob'
    assert np.allclose(cam.d, RobotStyleConfig().distortion)
    tf = first['/tf_static'].transforms[0]
    assert (tf.header.frame_id, tf.child_frame_id) == ('base_link', 'front_camera')
    fix = first['/gps/fix']
    assert fix.position_covariance_type == 2 and fix.position_covariance[0] == pytest.approx(2.25)
    assert first['/wheel/odometry'].child_frame_id == 'base_link'
    assert first['/imu/mag'].header.frame_id == 'base_link'


def test_robot_bag_is_the_same_drive_as_the_raw_bag(pair):
    raw, robot = pair
    a = read_drive(raw.path, load_images=False)
    b = read_drive(robot.path)
    assert b.roles['odom'] == '/wheel/odometry' and b.roles['image'].endswith('/compressed')
    for name in ('frame_t', 'odom_t', 'odom_pose', 'odom_pose_cov', 'imu_yaw', 'gt_t', 'gt_pose'):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    # The magnetometer gives the IMU's (noisy) heading once the declination is removed.
    dec = RobotStyleConfig().magnetometer.declination_rad
    yaw = [heading_from_field(m, dec) for m in b.mag_field]
    assert np.array_equal(b.mag_t, b.imu_t)
    assert np.allclose(wrap_angle(np.asarray(yaw) - b.imu_yaw), 0.0, atol=1e-9)
    assert np.allclose(np.linalg.norm(b.mag_field[:, :2], axis=1), 2.16e-5)
    # The camera is yawed on /tf_static, and each JPEG frame shows the camera's pose.
    mount = RobotStyleConfig().camera_yaw_rad
    assert b.camera_yaw() == pytest.approx(mount)
    assert b.static_tf['front_camera'][1] == (0.0, 0.0, 0.0)
    for k in (0, 20, len(b.frame_t) - 1):
        x, y, yaw_k = b.gt_at(b.frame_t[k])[0]
        want = pose_render(x, y, yaw_k + mount).astype(float)
        assert np.abs(b.frames[k] - want).mean() < 6.0  # JPEG at quality 90


def test_gps_fixes_wander_a_few_metres_at_the_fixed_rate(pair):
    _, robot = pair
    b = read_drive(robot.path, load_images=False)
    assert b.roles['fix'] == '/gps/fix'
    assert np.allclose(np.diff(b.fix_t), 0.1, atol=1e-6)       # rate_hz, no frame instants
    assert np.allclose(b.fix_var, [[2.25, 2.25, 9.0]])
    e, n, _ = LocalTangentPlane(*GEO_ORIGIN).to_enu(b.fix_llh[:, 0], b.fix_llh[:, 1], 0.0)
    truth = b.gt_at(b.fix_t)[:, :2]
    err = np.column_stack([e, n]) - truth
    dist = np.hypot(*err.T)
    assert 0.2 < dist.mean() < 8.0 and dist.max() < 15.0
    assert np.all(np.abs(np.diff(err, axis=0)) < 0.5)           # correlated, no jumps


def test_gauss_markov_gps_error_has_the_configured_statistics():
    cfg = GpsConfig(sigma_m=2.0, vertical_sigma_m=4.0, correlation_s=5.0)
    t = np.arange(0.0, 20000.0, 1.0)
    err = simulate_gps_error(t, cfg, np.random.default_rng(0))
    assert err[:, :2].std(0) == pytest.approx([2.0, 2.0], rel=0.1)
    assert err[:, 2].std() == pytest.approx(4.0, rel=0.1)
    lag = 5
    r = np.corrcoef(err[:-lag, 0], err[lag:, 0])[0, 1]
    assert r == pytest.approx(np.exp(-1.0), abs=0.05)
    again = simulate_gps_error(t[:50], cfg, np.random.default_rng(0))
    assert np.array_equal(again, err[:50])
    with pytest.raises(SimError):
        simulate_gps_error(t[::-1], cfg, np.random.default_rng(0))


def test_distorting_renderer_inverts_the_camera_model():
    cfg = RobotStyleConfig(width=160, height=120)

    def pattern(x, y, yaw, cam):
        # A smooth picture of the ray direction: undistorting must give it back.
        f = 0.5 * cam.width / np.tan(np.deg2rad(cam.hfov_deg) / 2)
        v, u = np.mgrid[0:cam.height, 0:cam.width] + 0.5
        xn, yn = (u - cam.width / 2) / f, (v - cam.height / 2) / f
        img = np.stack([128 + 100 * np.sin(3 * xn), 128 + 100 * np.cos(4 * yn),
                        128 + 60 * np.sin(2 * xn + 3 * yn)], -1)
        return np.clip(img, 0, 255).astype(np.uint8)

    render = DistortingRenderer(cfg, CameraConfig(), pattern)
    assert render.render_camera.hfov_deg > cfg.hfov_deg
    frame = render(0.0, 0.0, 0.0)
    assert frame.shape == (120, 160, 3)
    model = CameraModel(render.K, render.D, 'plumb_bob', (160, 120))
    assert model.hfov_deg == pytest.approx(cfg.hfov_deg, abs=1.0)
    # Undistort to a 90 deg pinhole view (OpenCV pixel centres) and compare with the pattern.
    rc = render.render_camera
    f = 0.5 * rc.width / np.tan(np.deg2rad(rc.hfov_deg) / 2)
    K_out = np.array([[f, 0, rc.width / 2 - 0.5], [0, f, rc.height / 2 - 0.5], [0, 0, 1]])
    back = model.render(frame, K_out, (rc.width, rc.height)).astype(float)
    want = pattern(0, 0, 0, rc).astype(float)
    c = (slice(rc.height // 2 - 40, rc.height // 2 + 40), slice(rc.width // 2 - 60,
                                                                rc.width // 2 + 60))
    assert np.abs(back[c] - want[c]).mean() < 2.0


def test_lens_and_style_refusals(tmp_path):
    with pytest.raises(ConfigError, match='folds back'):
        distorted_intrinsics(RobotStyleConfig(distortion=(-0.3, 0.0, 0.0, 0.0, 0.0)))
    # r_d = r - r^3 peaks at 0.385: the image edges (r_d = 0.4) have no undistorted ray.
    K = np.array([[400.0, 0.0, 159.5], [0.0, 400.0, 119.5], [0.0, 0.0, 1.0]])
    with pytest.raises(SimError, match='not invertible'):
        undistorted_rays(K, (-1.0, 0.0, 0.0, 0.0, 0.0), (320, 240))
    with pytest.raises(ConfigError, match='jpeg_quality'):
        RobotStyleConfig(jpeg_quality=0)
    with pytest.raises(ConfigError):
        RobotStyleConfig(camera_xyz_m=(0.5, 0.0))
    with pytest.raises(BagError, match='given as the image topic'):
        read_drive(write_test_drive(tmp_path / 'r', length_m=30.0, style='robot').path,
                   topics=BagTopics(image='/camera/image_raw'))
