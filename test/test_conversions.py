"""Message <-> array conversions: every encoding round-trips, every malformed input is rejected."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import PoseWithCovarianceStamped
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, MagneticField

from rewag_ros.base.frames import yaw_to_bearing_deg
from rewag_ros.io.camera_model import encode_image
from rewag_ros.io.magnetometer import field_in_body
from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes.conversions import InputError


def _rgb(h=5, w=7, seed=0):
    return np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)


@pytest.mark.parametrize('enc', ['rgb8', 'bgr8', 'rgba8', 'bgra8'])
def test_colour_encodings_round_trip_through_cdr(enc):
    """Encode -> serialize -> deserialize -> decode gives the same RGB pixels."""
    rgb = _rgb()
    msg = deserialize_message(serialize_message(cv.image_to_msg(rgb, encoding=enc)), Image)
    out = cv.image_from_msg(msg)
    assert out.dtype == np.uint8 and out.shape == (5, 7, 3) and out.flags.c_contiguous
    np.testing.assert_array_equal(out, rgb)


def test_mono8_and_padded_step():
    """mono8 becomes grey RGB; a row padding (step > width*ch) is stripped."""
    grey = np.arange(12, dtype=np.uint8).reshape(3, 4)
    msg = Image(height=3, width=4, encoding='mono8', step=6)
    padded = np.zeros((3, 6), np.uint8)
    padded[:, :4] = grey
    msg.data = padded.tobytes()
    out = cv.image_from_msg(msg)
    assert out.shape == (3, 4, 3)
    for c in range(3):
        np.testing.assert_array_equal(out[:, :, c], grey)


@pytest.mark.parametrize('mutate, reason', [
    (lambda m: setattr(m, 'encoding', '16UC1'), 'encoding'),
    (lambda m: setattr(m, 'encoding', ''), 'encoding'),
    (lambda m: setattr(m, 'height', 0), 'size'),
    (lambda m: setattr(m, 'width', 100000), 'size'),
    (lambda m: setattr(m, 'step', 3), 'size_mismatch'),
    (lambda m: setattr(m, 'data', bytes(m.data)[:-1]), 'size_mismatch'),
    (lambda m: setattr(m, 'data', bytes(m.data) + b'x'), 'size_mismatch'),
    (lambda m: setattr(m, 'height', m.height + 1), 'size_mismatch'),
])
def test_malformed_images_rejected_with_reason(mutate, reason):
    """Each malformation raises InputError with the diagnostics key."""
    msg = cv.image_to_msg(_rgb())
    mutate(msg)
    with pytest.raises(InputError) as exc:
        cv.image_from_msg(msg)
    assert exc.value.reason == reason


def test_camera_info():
    """A CameraInfo becomes a validated CameraModel; bad K and bad distortion are told apart."""
    msg = CameraInfo(width=640, height=480, distortion_model='plumb_bob')
    msg.k = [500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 1.0]
    msg.d = [-0.1, 0.01, 0.0, 0.0, 0.0]
    cam = cv.camera_model_from_msg(msg)
    assert cam.size == (640, 480) and cam.K[0, 0] == 500.0 and cam.K[1, 2] == 240.0
    assert cam.distortion_model == 'plumb_bob' and cam.D.shape == (5,)
    cases = (([0.0] * 9, [], 'camera_info'), ([math.nan] + [1.0] * 8, [], 'camera_info'),
             (msg.k, [0.1, math.nan, 0, 0, 0], 'distortion'), (msg.k, [0.1, 0.2], 'distortion'))
    for k, d, reason in cases:
        bad = CameraInfo(width=640, height=480, distortion_model='plumb_bob', k=k, d=d)
        with pytest.raises(InputError) as exc:
            cv.camera_model_from_msg(bad)
        assert exc.value.reason == reason, (k, d)


def test_compressed_images():
    """JPEG/PNG payloads decode to RGB; corrupt payloads and other codecs are rejected."""
    rgb = _rgb(40, 60)
    png = CompressedImage(format='rgb8; png compressed rgb8', data=encode_image(rgb, 'png'))
    np.testing.assert_array_equal(cv.compressed_image_from_msg(png), rgb)
    jpg = CompressedImage(format='rgb8; jpeg compressed bgr8', data=encode_image(rgb, 'jpeg'))
    assert cv.compressed_image_from_msg(jpg).shape == (40, 60, 3)
    cases = (('jpeg', b'', 'decode'), ('jpeg', bytes(jpg.data)[:200], 'decode'),
             ('', b'\x00' * 50, 'decode'), ('16UC1; compressedDepth', png.data, 'format'),
             ('tiff', png.data, 'format'))
    for fmt, data, reason in cases:
        with pytest.raises(InputError) as exc:
            cv.compressed_image_from_msg(CompressedImage(format=fmt, data=data))
        assert exc.value.reason == reason, fmt


def test_magnetic_field_and_imu_orientation():
    """A MagneticField gives the true yaw (declination, tilt); bad fields are rejected."""
    msg = MagneticField()
    msg.header.stamp = cv.sec_to_stamp(3.5)
    m = field_in_body(0.7, 0.1, roll=0.2, pitch=-0.1)
    msg.magnetic_field.x, msg.magnetic_field.y, msg.magnetic_field.z = (float(v) for v in m)
    imu = cv.imu_msg(3.5, 0.0)
    cr, sr, cp, sp = math.cos(0.1), math.sin(0.1), math.cos(-0.05), math.sin(-0.05)
    imu.orientation.x, imu.orientation.y = sr * cp, cr * sp
    imu.orientation.z, imu.orientation.w = -sr * sp, cr * cp
    _, q = cv.imu_orientation_from_msg(imu)
    t, yaw = cv.magnetic_yaw_from_msg(msg, 0.1, q)
    assert t == 3.5 and yaw == pytest.approx(0.7, abs=1e-9)
    msg.magnetic_field.x = math.nan
    with pytest.raises(InputError) as exc:
        cv.magnetic_yaw_from_msg(msg)
    assert exc.value.reason == 'field'


def test_odometry_imu_compass():
    """Odometry/Imu give the ENU yaw; compass bearing 90 deg (east) is yaw 0; bad values fail."""
    t, x, y, yaw = cv.odometry_from_msg(cv.odometry_msg(12.25, 3.0, -4.0, 2.5))
    assert (t, x, y) == (12.25, 3.0, -4.0) and yaw == pytest.approx(2.5)
    t, yaw = cv.imu_yaw_from_msg(cv.imu_msg(1.5, -2.0))
    assert t == 1.5 and yaw == pytest.approx(-2.0)
    assert cv.compass_yaw(90.0) == pytest.approx(0.0, abs=1e-12)
    assert cv.compass_yaw(math.pi, units='rad') == pytest.approx(-math.pi / 2)
    # declination: magnetic bearing + east declination = true bearing
    yaw = cv.compass_yaw(10.0, declination_rad=math.radians(5.0))
    assert yaw_to_bearing_deg(yaw) == pytest.approx(15.0)
    bad = cv.odometry_msg(0.0, 0.0, 0.0, 0.0)
    bad.pose.pose.position.x = math.nan
    with pytest.raises(InputError, match='non_finite'):
        cv.odometry_from_msg(bad)
    bad = cv.odometry_msg(0.0, 0.0, 0.0, 0.0)
    bad.pose.pose.orientation.w = 0.0
    with pytest.raises(InputError, match='quaternion'):
        cv.odometry_from_msg(bad)
    imu = cv.imu_msg(0.0, 0.0)
    imu.orientation_covariance[0] = -1.0
    with pytest.raises(InputError, match='no_orientation'):
        cv.imu_yaw_from_msg(imu)
    for b in (math.inf, math.nan, 1e9):
        with pytest.raises(InputError):
            cv.compass_yaw(b)
    bad = cv.odometry_msg(0.0, 0.0, 0.0, 0.0)
    bad.header.stamp.nanosec = 2_000_000_000
    with pytest.raises(InputError, match='stamp'):
        cv.odometry_from_msg(bad)


def test_pose_covariance_row_major_round_trip():
    """pose_msg packs row-major 6x6 (x, y, ..., yaw); reading it back gives the same numbers."""
    cov_xy = np.array([[4.0, 1.5], [1.5, 9.0]])
    msg = cv.pose_msg(np.array([10.0, -20.0]), cov_xy, 1.0, 0.25, cv.sec_to_stamp(3.5))
    c = np.asarray(msg.pose.covariance)
    assert c[0] == 4.0 and c[1] == 1.5 and c[6] == 1.5 and c[7] == 9.0 and c[35] == 0.25
    assert np.count_nonzero(c) == 5
    msg = deserialize_message(serialize_message(msg), PoseWithCovarianceStamped)
    mean, cov = cv.pose_covariance_from_msg(msg)
    np.testing.assert_allclose(mean, [10.0, -20.0, 1.0])
    np.testing.assert_allclose(cov, [[4.0, 1.5, 0.0], [1.5, 9.0, 0.0], [0.0, 0.0, 0.25]])
    np.testing.assert_allclose(cv.unpack_covariance(msg.pose.covariance)[:2, :2], cov_xy)


def test_initialpose_rejections():
    """Wrong frame, NaN, negative variance and a non-PSD block are rejected."""
    ok = cv.initialpose_msg(1.0, 2.0, 0.0, np.eye(2), 0.1)
    cv.pose_covariance_from_msg(ok)
    cases = []
    m = cv.initialpose_msg(1.0, 2.0, 0.0, np.eye(2), 0.1, frame_id='odom')
    cases.append((m, 'frame'))
    m = cv.initialpose_msg(math.inf, 2.0, 0.0, np.eye(2), 0.1)
    cases.append((m, 'non_finite'))
    m = cv.initialpose_msg(1.0, 2.0, 0.0, np.array([[-1.0, 0], [0, 1.0]]), 0.1)
    cases.append((m, 'covariance'))
    m = cv.initialpose_msg(1.0, 2.0, 0.0, np.array([[1.0, 5.0], [5.0, 1.0]]), 0.1)
    cases.append((m, 'covariance'))
    for m, reason in cases:
        with pytest.raises(InputError) as exc:
            cv.pose_covariance_from_msg(m)
        assert exc.value.reason == reason


def test_particles_decimated_and_fix():
    """The PoseArray holds at most max_out evenly spread particles; NavSatFix carries the cov."""
    parts = np.stack([np.arange(1000.0), np.zeros(1000)], axis=1)
    msg = cv.particles_msg(parts, 0.5, cv.sec_to_stamp(1.0), max_out=100)
    assert len(msg.poses) == 100 and msg.header.frame_id == 'map'
    xs = [p.position.x for p in msg.poses]
    assert xs[0] == 0.0 and xs[-1] == 999.0 and np.all(np.diff(xs) > 0)
    assert len(cv.particles_msg(parts[:10], 0.0, cv.sec_to_stamp(1.0), 100).poses) == 10
    fix = cv.fix_msg(47.0, 8.0, 0.0, np.diag([4.0, 9.0]), cv.sec_to_stamp(1.0))
    assert fix.position_covariance[0] == 4.0 and fix.position_covariance[4] == 9.0
    assert cv.sec_to_stamp(1.25).nanosec == 250_000_000


def test_map_to_odom_composes_back_to_the_estimate():
    """T(map->odom) * T(odom->base) == T(map->base) for random poses."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        est, yaw = rng.uniform(-500, 500, 2), rng.uniform(-np.pi, np.pi)
        odom = (*rng.uniform(-100, 100, 2), rng.uniform(-np.pi, np.pi))
        x, y, a = cv.map_to_odom(est, yaw, odom)
        c, s = np.cos(a), np.sin(a)
        bx, by = x + c * odom[0] - s * odom[1], y + s * odom[0] + c * odom[1]
        np.testing.assert_allclose([bx, by], est, atol=1e-9)
        assert np.angle(np.exp(1j * (a + odom[2] - yaw))) == pytest.approx(0.0, abs=1e-9)
    msg = cv.map_to_odom_msg(np.array([1.0, 2.0]), 0.5, (0.0, 0.0, 0.0), cv.sec_to_stamp(1.0))
    assert (msg.header.frame_id, msg.child_frame_id) == ('map', 'odom')
    assert msg.transform.rotation.z == pytest.approx(np.sin(0.25))


def test_mounting_yaw_of_body_and_optical_camera_frames():
    """A camera frame looks along x, an ``*optical*`` frame along z; both give the mount yaw."""
    from types import SimpleNamespace

    from rewag_ros.nodes.inputs import mounting_yaw

    def quat(R):
        w = math.sqrt(max(0.0, 1.0 + R[0, 0] + R[1, 1] + R[2, 2])) / 2.0
        return SimpleNamespace(x=(R[2, 1] - R[1, 2]) / (4 * w), y=(R[0, 2] - R[2, 0]) / (4 * w),
                               z=(R[1, 0] - R[0, 1]) / (4 * w), w=w)

    c, s = math.cos(0.3), math.sin(0.3)
    yawed = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    optical = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # z fwd, x right
    assert mounting_yaw(quat(yawed), 'front_camera') == pytest.approx(0.3)
    assert mounting_yaw(quat(yawed @ optical), 'front_camera_optical_frame') == pytest.approx(0.3)
    assert mounting_yaw(quat(yawed @ optical), 'front_camera') != pytest.approx(0.3)
