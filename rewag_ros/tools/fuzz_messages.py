"""
Malformed ROS messages of every kind the geolocalizer takes, for the fuzz benchmark and tests.

`MALFORMATIONS` names each malformation with the topic it goes to, the input kind and reason
the node's ``/diagnostics`` count it under (reason None: any) and a factory ``(rng, i) -> msg``.
Two input profiles cover both image transports and every heading source (`PROFILES`): ``raw``
(``sensor_msgs/Image``, ``Float64`` compass) and ``robot`` (JPEG/PNG ``CompressedImage``,
``MagneticField`` tilt-compensated by an ``Imu``); each profile has the node parameters that
make the node listen to its topics.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu, MagneticField
from std_msgs.msg import Float64

from rewag_ros.io.camera_model import encode_image
from rewag_ros.nodes import conversions as cv

# topic key -> (message type, topic the node subscribes by default)
TOPICS: dict[str, tuple[type, str]] = {
    'image': (Image, '/camera/image_raw'),
    'compressed': (CompressedImage, '/camera/image_raw/compressed'),
    'camera_info': (CameraInfo, '/camera/camera_info'),
    'odom': (Odometry, '/odom'),
    'compass': (Float64, '/compass/bearing_deg'),
    'magnetometer': (MagneticField, '/imu/mag'),
    'imu': (Imu, '/imu/data'),
    'initialpose': (PoseWithCovarianceStamped, '/initialpose'),
}

# profile -> (topic keys it publishes on, node parameters that subscribe to them)
PROFILES: dict[str, tuple[tuple[str, ...], dict]] = {
    'raw': (('image', 'camera_info', 'odom', 'compass', 'initialpose'),
            {'image_transport': 'raw', 'heading_source': 'compass'}),
    'robot': (('compressed', 'camera_info', 'odom', 'magnetometer', 'imu', 'initialpose'),
              {'image_transport': 'compressed', 'heading_source': 'magnetometer',
               'tilt_compensation': True}),
}


@dataclass(frozen=True)
class Malformation:
    """One malformation: topic key, the node's counter (kind, reason or None) and a factory."""

    topic: str
    kind: str
    reason: str | None
    make: Callable


def _img(rng, enc='rgb8', h=8, w=8) -> Image:
    return cv.image_to_msg(rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
                           cv.sec_to_stamp(1.0), encoding=enc)


def _bad_encoding(rng, i):
    m = _img(rng)
    m.encoding = ['16UC1', 'yuv422', '', 'RGB8x', '32FC1', 'bayer_rggb8'][i % 6]
    return m


def _truncated(rng, i):
    m = _img(rng)
    m.data = bytes(m.data)[:-(1 + i % 7)]
    return m


def _step_too_small(rng, i):
    m = _img(rng)
    m.step = m.width * 3 - 1 - i % 5
    return m


def _zero_size(rng, i):
    m = _img(rng)
    m.height, m.width, m.step, m.data = 0, [0, 8][i % 2], 0, b''
    return m


def _absurd_size(rng, i):
    m = Image(height=100_000 + i, width=100_000, encoding='rgb8', step=300_000)
    return m


def _bad_stamp(rng, i):
    m = _img(rng)
    m.header.stamp.nanosec = 1_000_000_000 + i
    return m


def _bad_k(rng, i):
    m = CameraInfo(width=8, height=8)
    m.k = [[0.0] * 9, [math.nan] * 9, [-5.0, 0, 4, 0, -5.0, 4, 0, 0, 1]][i % 3]
    return m


def _odom_nan(rng, i):
    m = cv.odometry_msg(1.0, 0.0, 0.0, 0.0)
    m.pose.pose.position.x = [math.nan, math.inf, -math.inf][i % 3]
    return m


def _odom_bad_quat(rng, i):
    m = cv.odometry_msg(1.0, 0.0, 0.0, 0.0)
    q = m.pose.pose.orientation
    q.x, q.y, q.z, q.w = [(0.0, 0.0, 0.0, 0.0), (math.nan, 0.0, 0.0, 1.0),
                          (3.0, 3.0, 3.0, 3.0)][i % 3]
    return m


def _compass_bad(rng, i):
    return Float64(data=[math.nan, math.inf, -math.inf, 1e12][i % 4])


def _initialpose_bad(rng, i):
    k = i % 4
    m = cv.initialpose_msg(10.0, 10.0, 0.0, np.eye(2), 0.1)
    if k == 0:
        m.header.frame_id = 'odom'
    elif k == 1:
        m.pose.pose.position.y = math.nan
    elif k == 2:
        c = list(m.pose.covariance)
        c[0] = -1.0
        m.pose.covariance = c
    else:
        c = list(m.pose.covariance)
        c[7] = math.inf
        m.pose.covariance = c
    return m


_JPEG = encode_image(np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8))


def _corrupt_compressed(rng, i):
    k = i % 6
    data = [b'', _JPEG[:2 + i % 200], _JPEG[:-(2 + i % 50)], rng.bytes(64 + i % 500),
            b'\xff\xd8' + rng.bytes(300) + b'\xff\xd9', b'\x89PNG\r\n\x1a\n' + rng.bytes(40)][k]
    m = CompressedImage(format='rgb8; jpeg compressed bgr8', data=data)
    m.header.stamp = cv.sec_to_stamp(1.0)
    return m


def _compressed_format(rng, i):
    m = CompressedImage(format=['16UC1; compressedDepth', 'tiff', 'h264', 'bgr8; webp'][i % 4],
                        data=_JPEG)
    m.header.stamp = cv.sec_to_stamp(1.0)
    return m


def _bad_distortion(rng, i):
    m = CameraInfo(width=8, height=8, k=[8.0, 0, 4, 0, 8.0, 4, 0, 0, 1])
    m.distortion_model, m.d = [('plumb_bob', [0.1, math.nan, 0, 0, 0]),
                               ('plumb_bob', [0.1, 0.2, 0.3]),
                               ('rational_polynomial', [0.1] * 5),
                               ('equidistant', [math.inf, 0, 0, 0]),
                               ('plumb_bob', [1e9, 0, 0, 0, 0]),
                               ('plumb_bob', [-40.0, 0, 0, 0, 0]),
                               ('fancy_lens', [0.1, 0, 0, 0, 0])][i % 7]
    return m


def _bad_field(rng, i):
    m = MagneticField()
    m.header.stamp = cv.sec_to_stamp(1.0)
    f = m.magnetic_field
    f.x, f.y, f.z = [(math.nan, 0.0, 0.0), (0.0, 0.0, 0.0), (50.0, 0.0, -40.0),
                     (1e-8, 0.0, 5e-5), (math.inf, 1e-5, 0.0)][i % 5]
    return m


def _bad_imu(rng, i):
    m = cv.imu_msg(1.0, 0.0)
    if i % 2:
        m.orientation_covariance[0] = -1.0
    else:
        m.orientation.w = [0.0, math.nan][i // 2 % 2]
    return m


# name -> what it is (`Malformation`)
MALFORMATIONS: dict[str, Malformation] = {
    'image_encoding': Malformation('image', 'image', 'encoding', _bad_encoding),
    'image_truncated': Malformation('image', 'image', 'size_mismatch', _truncated),
    'image_step': Malformation('image', 'image', 'size_mismatch', _step_too_small),
    'image_zero': Malformation('image', 'image', 'size', _zero_size),
    'image_absurd': Malformation('image', 'image', 'size', _absurd_size),
    'image_stamp': Malformation('image', 'image', 'stamp', _bad_stamp),
    'compressed_corrupt': Malformation('compressed', 'image', 'decode', _corrupt_compressed),
    'compressed_format': Malformation('compressed', 'image', 'format', _compressed_format),
    'camera_info_k': Malformation('camera_info', 'camera_info', 'camera_info', _bad_k),
    'camera_info_distortion': Malformation('camera_info', 'camera_info', 'distortion',
                                           _bad_distortion),
    'odom_non_finite': Malformation('odom', 'odom', 'non_finite', _odom_nan),
    'odom_quaternion': Malformation('odom', 'odom', None, _odom_bad_quat),
    'compass_bad': Malformation('compass', 'compass', None, _compass_bad),
    'magnetometer_bad': Malformation('magnetometer', 'magnetometer', 'field', _bad_field),
    'imu_orientation_bad': Malformation('imu', 'imu', None, _bad_imu),
    'initialpose_bad': Malformation('initialpose', 'initialpose', None, _initialpose_bad),
}


def malformations(profile: str = 'raw') -> dict[str, Malformation]:
    """Return the malformations a node listening with input ``profile`` (`PROFILES`) gets."""
    topics = PROFILES[profile][0]
    return {k: m for k, m in MALFORMATIONS.items() if m.topic in topics}


def fuzz_stream(n: int, seed: int = 0, profile: str = 'raw'
                ) -> Iterator[tuple[str, Malformation, object]]:
    """``n`` malformed messages ``(name, malformation, msg)``, cycling every kind of profile."""
    rng = np.random.default_rng(seed)
    table = malformations(profile)
    names = list(table)
    for i in range(n):
        name = names[i % len(names)]
        yield name, table[name], table[name].make(rng, i // len(names))
