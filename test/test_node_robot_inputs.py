"""A robot's own inputs through the node: JPEG frames, a distorted mounted camera, magnetometer."""

from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.qos import qos_profile_sensor_data
from ros_helpers import (
    assert_accounted,
    diag_values,
    geolocalizer_session,
)
from sensor_msgs.msg import CameraInfo, CompressedImage, Imu, MagneticField

from rewag_ros.io.camera_model import encode_image
from rewag_ros.io.magnetometer import field_in_body
from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes.geolocalizer import POSE_QOS

W, H = 160, 120
ROLL, PITCH, DECL, MOUNT = 0.25, -0.2, 0.1, 0.3   # tilt 14/-11 deg: uncompensated 10 deg off


def _camera_info(hfov_deg: float) -> CameraInfo:
    f = W / 2 / math.tan(math.radians(hfov_deg) / 2)
    return CameraInfo(width=W, height=H, distortion_model='plumb_bob',
                      k=[f, 0.0, W / 2, 0.0, f, H / 2, 0.0, 0.0, 1.0],
                      d=[-0.1, 0.01, 0.0, 0.0, 0.0])


def _imu(t: float, yaw: float) -> Imu:
    msg = cv.imu_msg(t, yaw)
    cr, sr = math.cos(ROLL / 2), math.sin(ROLL / 2)
    cp, sp = math.cos(PITCH / 2), math.sin(PITCH / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    q = msg.orientation
    q.x, q.y = sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy
    q.z, q.w = cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy
    return msg


def _field(t: float, yaw: float) -> MagneticField:
    msg = MagneticField()
    msg.header.stamp = cv.sec_to_stamp(t)
    msg.header.frame_id = 'base_link'
    m = field_in_body(yaw, DECL, roll=ROLL, pitch=PITCH)
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (float(v) for v in m)
    return msg


def _tf_static(yaw: float):
    from geometry_msgs.msg import TransformStamped
    from tf2_msgs.msg import TFMessage
    tr = TransformStamped()
    tr.header.frame_id, tr.child_frame_id = 'base_link', 'front_camera'
    tr.transform.translation.x = 0.5
    tr.transform.rotation.z, tr.transform.rotation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    other = TransformStamped()
    other.header.frame_id, other.child_frame_id = 'base_link', 'lidar'
    other.transform.rotation.w = 1.0
    return TFMessage(transforms=[other, tr])


@pytest.mark.parametrize('mount_from', ['parameter', 'tf_static'])
def test_compressed_distorted_magnetometer_mounted_camera(tmp_path, tiny_assets, mount_from):
    """
    The pose's yaw is the base's: tilt-compensated, declination applied, camera mount removed.

    The mount comes from ``camera_yaw_rad`` or, overriding it, from /tf_static. Corrupt JPEGs
    are rejected 'decode'; a narrow camera is warned about once; every message is accounted for.
    """
    if mount_from == 'tf_static':
        pytest.importorskip('tf2_msgs.msg', reason='tf2_msgs is not built')
    weights, db = tiny_assets
    params = {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 2000,
        'diagnostics_period_s': 0.2, 'image_transport': 'compressed',
        'heading_source': 'magnetometer', 'magnetic_declination_rad': DECL,
        'camera_yaw_rad': MOUNT if mount_from == 'parameter' else -0.5,
        'localizer.update_min_d': 2.0, 'particle_cloud_type': 'pose_array'}
    yaw = 0.7
    with geolocalizer_session(tmp_path, params) as (_, lis, node):
        lis.subscribe(DiagnosticArray, '/diagnostics')
        lis.subscribe(PoseWithCovarianceStamped, '/geolocalizer/pose', POSE_QOS)
        lis.subscribe(PoseArray, '/geolocalizer/particles', qos_profile_sensor_data)
        img = lis.publisher(CompressedImage, '/camera/image_raw/compressed', 100)
        info = lis.publisher(CameraInfo, '/camera/camera_info', 10)
        odom = lis.publisher(Odometry, '/odom', 100)
        imu = lis.publisher(Imu, '/imu/data', 100)
        mag = lis.publisher(MagneticField, '/imu/mag', 100)
        init = lis.publisher(PoseWithCovarianceStamped, '/initialpose', 10)
        assert lis.spin_until(lambda: diag_values(lis).get('state') == 'active', 30), \
            node.output()
        pubs = (img, info, odom, imu, mag, init)
        assert lis.spin_until(lambda: all(p.get_subscription_count() for p in pubs), 10)
        if mount_from == 'tf_static':
            from rclpy.qos import DurabilityPolicy, QoSProfile
            from tf2_msgs.msg import TFMessage
            latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
            lis.publisher(TFMessage, '/tf_static', latched).publish(_tf_static(MOUNT))
        lis.spin_for(1.0)
        rgb = np.random.default_rng(0).integers(0, 256, (H, W, 3), dtype=np.uint8)
        jpeg = encode_image(rgb)
        init.publish(cv.initialpose_msg(300.0, 300.0, 0.0, np.eye(2) * 4.0, 0.01))
        for i in range(31):
            t = 1.0 + 0.2 * i
            x, y = i * math.cos(yaw), i * math.sin(yaw)
            info.publish(_camera_info(100.0))
            imu.publish(_imu(t, yaw))
            mag.publish(_field(t, yaw))
            odom.publish(cv.odometry_msg(t, x, y, 0.0))
            lis.spin_for(0.03)
            if i % 3 == 0:
                msg = CompressedImage(format='rgb8; jpeg compressed bgr8', data=jpeg)
                msg.header.stamp, msg.header.frame_id = cv.sec_to_stamp(t), 'front_camera'
                img.publish(msg)
                bad = CompressedImage(format='jpeg', data=jpeg[:len(jpeg) // 2])
                bad.header.stamp = msg.header.stamp
                img.publish(bad)
            lis.spin_for(0.05)
        assert lis.spin_until(lambda: len(lis.got['/geolocalizer/pose']) >= 3, 20), \
            (node.output(), diag_values(lis))
        for _ in range(3):
            info.publish(_camera_info(45.0))
            lis.spin_for(0.2)
        # frames of the narrow camera reach the model as its own pinhole view, which the
        # model crops itself (`CameraModel.for_crop`): still used, one pose each
        poses = len(lis.got['/geolocalizer/pose'])
        for i in range(31, 37):
            t = 1.0 + 0.2 * i
            imu.publish(_imu(t, yaw))
            mag.publish(_field(t, yaw))
            odom.publish(cv.odometry_msg(t, i * math.cos(yaw), i * math.sin(yaw), 0.0))
            lis.spin_for(0.03)
            if i % 3 == 0:
                msg = CompressedImage(format='jpeg', data=jpeg)
                msg.header.stamp, msg.header.frame_id = cv.sec_to_stamp(t), 'front_camera'
                img.publish(msg)
            lis.spin_for(0.05)
        assert lis.spin_until(lambda: len(lis.got['/geolocalizer/pose']) >= poses + 2, 20), \
            (node.output(), diag_values(lis))
        assert lis.spin_until(lambda: diag_values(lis).get('in_flight_total') == '0'
                              and int(diag_values(lis).get('used.camera_info', 0)) >= 20, 10)
        lis.spin_for(0.5)
        d = diag_values(lis)
    out = node.output()
    mean, cov = cv.pose_covariance_from_msg(lis.got['/geolocalizer/pose'][-1][1])
    assert mean[2] == pytest.approx(yaw, abs=0.06), (mean, d)   # not yaw + MOUNT, not tilted
    assert 0.0 < cov[2, 2] < 0.05
    cloud = lis.got['/geolocalizer/particles'][-1][1].poses
    cloud_yaw = np.angle(np.mean([complex(p.orientation.w, p.orientation.z) ** 2 for p in cloud]))
    assert cloud_yaw == pytest.approx(yaw, abs=0.06)     # the particles show the base's heading
    assert int(d['rejected.image.decode']) >= 5 and int(d['used.image']) >= 3, d
    assert int(d['used.magnetometer']) >= 25 and int(d['used.imu']) >= 25, d
    assert not [k for k in d if k.startswith('rejected.') and k != 'rejected.image.decode'], d
    assert out.count('camera HFOV 45.') == 1 and '< 60 deg' in out, out
    if mount_from == 'tf_static':
        assert f'camera mounting yaw {MOUNT:.4f} rad from /tf_static' in out, out
        assert d['used.tf_static'] == '1', d
    assert_accounted(d, ('image', 'camera_info', 'odom', 'imu', 'magnetometer',
                         'initialpose'))
