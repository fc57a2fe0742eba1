"""
ROS message <-> numpy conversions for the geolocalizer node, with full input validation.

Every ``*_from_msg`` function either returns clean, finite arrays or raises `InputError`, whose
``reason`` is a short machine-readable key (``'encoding'``, ``'size'``, ``'size_mismatch'``,
``'non_finite'``, ``'frame'``, ...) that the node counts in its diagnostics. Nothing here keeps
state or knows about localization; the node schedules, the core localizes.

Conventions (REP-103/105): map frame ENU, yaw CCW from east in radians; compass bearing 0 = north,
clockwise. Covariances on the wire are row-major 6x6 over (x, y, z, roll, pitch, yaw).
"""

from __future__ import annotations

import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Pose, PoseArray, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import (
    CameraInfo,
    CompressedImage,
    Image,
    Imu,
    MagneticField,
    NavSatFix,
    NavSatStatus,
)

from rewag_ros.base.errors import RewagError, ShapeError
from rewag_ros.base.frames import bearing_deg_to_yaw, quaternion_to_yaw, wrap_angle
from rewag_ros.io import camera_model, magnetometer

# encoding -> number of channels
ENCODINGS: dict[str, int] = {'rgb8': 3, 'bgr8': 3, 'rgba8': 4, 'bgra8': 4, 'mono8': 1}
MAX_SIDE_PX = 8192
MAX_PIXELS = 40_000_000


class InputError(RewagError, ValueError):
    """A message failed validation; ``reason`` is the diagnostics counter key."""

    def __init__(self, reason: str, message: str):
        super().__init__(f'{reason}: {message}')
        self.reason = reason


# --------------------------------------------------------------------------- time

def stamp_to_sec(stamp: Time) -> float:
    """builtin_interfaces/Time -> seconds (float); rejects a malformed nanosec field."""
    if not 0 <= stamp.nanosec < 1_000_000_000:
        raise InputError('stamp', f'nanosec {stamp.nanosec} outside [0, 1e9)')
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def sec_to_stamp(t: float) -> Time:
    """Seconds (finite float) -> builtin_interfaces/Time."""
    if not math.isfinite(t):
        raise InputError('stamp', f'time {t} is not finite')
    ns = round(t * 1e9)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


# --------------------------------------------------------------------------- images

def image_from_msg(msg: Image) -> np.ndarray:
    """
    sensor_msgs/Image (rgb8, bgr8, rgba8, bgra8, mono8) -> (H, W, 3) uint8 RGB, contiguous.

    Checks the encoding, that height/width are positive and not absurd (<= 8192 px a side,
    <= 40 Mpx), that ``step >= width * channels`` and that ``len(data) == step * height``.
    """
    enc = str(msg.encoding).lower()
    if enc not in ENCODINGS:
        raise InputError('encoding', f'unsupported encoding {msg.encoding!r}; '
                                     f'supported: {sorted(ENCODINGS)}')
    ch = ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    if h <= 0 or w <= 0:
        raise InputError('size', f'image size {w}x{h} is empty')
    if h > MAX_SIDE_PX or w > MAX_SIDE_PX or h * w > MAX_PIXELS:
        raise InputError('size', f'image size {w}x{h} is absurd (max {MAX_SIDE_PX} px a side, '
                                 f'{MAX_PIXELS} px)')
    if step < w * ch or step > 4 * w * ch + 64:
        raise InputError('size_mismatch', f'step {step} does not fit width {w} x {ch} channels')
    n = len(msg.data)
    if n != step * h:
        raise InputError('size_mismatch', f'data has {n} bytes, expected step*height = '
                                          f'{step}*{h} = {step * h}')
    buf = np.frombuffer(memoryview(msg.data), dtype=np.uint8) if n else np.zeros(0, np.uint8)
    px = buf.reshape(h, step)[:, :w * ch].reshape(h, w, ch)
    if enc == 'mono8':
        out = np.repeat(px, 3, axis=2)
    elif enc in ('rgb8', 'rgba8'):
        out = px[:, :, :3]
    else:  # bgr8, bgra8
        out = px[:, :, 2::-1]
    return np.ascontiguousarray(out)


def image_to_msg(rgb: np.ndarray, stamp: Time | None = None, frame_id: str = 'camera',
                 encoding: str = 'rgb8') -> Image:
    """(H, W, 3) uint8 RGB -> sensor_msgs/Image in ``encoding`` (rgb8/bgr8/rgba8/bgra8/mono8)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ShapeError(f'image must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}')
    if encoding not in ENCODINGS:
        raise InputError('encoding', f'unsupported encoding {encoding!r}')
    if encoding == 'rgb8':
        px = rgb
    elif encoding == 'bgr8':
        px = rgb[:, :, ::-1]
    elif encoding == 'mono8':
        px = rgb.mean(axis=2, keepdims=True).round().astype(np.uint8)
    else:
        alpha = np.full(rgb.shape[:2] + (1,), 255, np.uint8)
        px = np.concatenate([rgb if encoding == 'rgba8' else rgb[:, :, ::-1], alpha], axis=2)
    px = np.ascontiguousarray(px)
    msg = Image()
    if stamp is not None:
        msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(px.shape[0]), int(px.shape[1])
    msg.encoding = encoding
    msg.is_bigendian = 0
    msg.step = int(px.shape[1] * px.shape[2])
    msg.data = px.tobytes()
    return msg


def compressed_image_from_msg(msg: CompressedImage) -> np.ndarray:
    """
    sensor_msgs/CompressedImage (JPEG/PNG, as image_transport writes) -> (H, W, 3) uint8 RGB.

    ``format`` may be empty, ``'jpeg'``/``'png'`` or image_transport's ``'<encoding>; jpeg
    compressed <encoding>'``; other codecs (``compressedDepth``, ...) are rejected ('format'), an
    undecodable payload is rejected ('decode', `rewag_ros.io.camera_model.decode_image`).
    """
    fmt = str(msg.format).lower()
    if 'depth' in fmt or (fmt and 'jpeg' not in fmt and 'jpg' not in fmt and 'png' not in fmt):
        raise InputError('format', f'compressed format {msg.format!r} is not JPEG or PNG')
    try:
        return camera_model.decode_image(msg.data)
    except camera_model.ImageDecodeError as exc:
        raise InputError('decode', str(exc)) from None


def camera_model_from_msg(msg: CameraInfo) -> camera_model.CameraModel:
    """
    sensor_msgs/CameraInfo -> `CameraModel` (K, D, distortion model, size), validated once.

    Rejects ('camera_info') K with NaN/inf or non-positive focal lengths and an empty or absurd
    size, and ('distortion') NaN/inf, too many/few or absurd coefficients for the model.
    """
    try:
        return camera_model.CameraModel(msg.k, msg.d, msg.distortion_model,
                                        (msg.width, msg.height))
    except camera_model.CameraModelError as exc:
        raise InputError(exc.what, str(exc)) from None


# --------------------------------------------------------------------------- odometry / heading

def _finite(name: str, *values: float) -> None:
    if not all(math.isfinite(v) for v in values):
        raise InputError('non_finite', f'{name} contains NaN/inf: {values}')


def _yaw_of(q, name: str) -> float:
    _finite(name, q.x, q.y, q.z, q.w)
    norm = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    if not 0.5 < norm < 1.5:
        raise InputError('quaternion', f'{name} quaternion norm {norm:.3g} is not ~1')
    return float(quaternion_to_yaw(q.x / norm, q.y / norm, q.z / norm, q.w / norm))


def odometry_from_msg(msg: Odometry) -> tuple[float, float, float, float]:
    """nav_msgs/Odometry -> (t, x, y, yaw) of base_link in the odom frame."""
    p = msg.pose.pose.position
    _finite('odometry position', p.x, p.y, p.z)
    yaw = _yaw_of(msg.pose.pose.orientation, 'odometry orientation')
    return stamp_to_sec(msg.header.stamp), float(p.x), float(p.y), yaw


def imu_yaw_from_msg(msg: Imu) -> tuple[float, float]:
    """sensor_msgs/Imu orientation -> (t, ENU yaw rad); orientation_covariance[0] == -1 rejects."""
    t, q = imu_orientation_from_msg(msg)
    return t, float(quaternion_to_yaw(*q))


def imu_orientation_from_msg(msg: Imu) -> tuple[float, tuple[float, float, float, float]]:
    """sensor_msgs/Imu -> (t, unit quaternion (x, y, z, w)); rejects a missing orientation."""
    if msg.orientation_covariance[0] == -1.0:
        raise InputError('no_orientation', 'Imu orientation_covariance[0] == -1 (no orientation)')
    q = msg.orientation
    _yaw_of(q, 'imu orientation')
    n = math.sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w)
    return stamp_to_sec(msg.header.stamp), (q.x / n, q.y / n, q.z / n, q.w / n)


def magnetic_yaw_from_msg(msg: MagneticField, declination_rad: float = 0.0,
                          orientation=None) -> tuple[float, float]:
    """
    sensor_msgs/MagneticField (T, base_link) -> (t, true ENU yaw rad).

    ``orientation``: an Imu quaternion ``(x, y, z, w)`` whose roll/pitch tilt-compensate the
    field (`rewag_ros.io.magnetometer`); rejects ('field') NaN, absurd or vertical fields.
    """
    t = stamp_to_sec(msg.header.stamp)
    m = msg.magnetic_field
    try:
        return t, magnetometer.heading_from_field((m.x, m.y, m.z), declination_rad, orientation)
    except magnetometer.MagneticFieldError as exc:
        raise InputError('field', str(exc)) from None


def compass_yaw(bearing: float, units: str = 'deg', declination_rad: float = 0.0) -> float:
    """Compass bearing (0 = north, clockwise, in ``units`` 'deg' or 'rad') -> ENU yaw (rad)."""
    _finite('compass bearing', bearing)
    if abs(bearing) > 1e4:
        raise InputError('range', f'compass bearing {bearing} is absurd')
    deg = float(bearing) if units == 'deg' else math.degrees(float(bearing))
    return float(bearing_deg_to_yaw(deg, declination_rad))


# --------------------------------------------------------------------------- poses

def pose_covariance_from_msg(msg: PoseWithCovarianceStamped,
                             frame_id: str = 'map') -> tuple[np.ndarray, np.ndarray]:
    """
    Read an initial pose: (mean (3,) = x, y, yaw; cov (3, 3) over x, y, yaw).

    Rejects another frame than ``frame_id`` (empty is accepted), NaN/inf, negative variances and
    an x/y block that is not positive semi-definite.
    """
    if msg.header.frame_id not in ('', frame_id):
        raise InputError('frame', f'initial pose in frame {msg.header.frame_id!r}, '
                                  f'expected {frame_id!r}')
    p = msg.pose.pose.position
    _finite('initial pose position', p.x, p.y)
    yaw = _yaw_of(msg.pose.pose.orientation, 'initial pose orientation')
    c6 = np.asarray(msg.pose.covariance, dtype=float)
    if c6.shape != (36,):
        raise InputError('covariance', f'covariance has {c6.size} entries, expected 36')
    if not np.all(np.isfinite(c6)):
        raise InputError('non_finite', 'initial pose covariance contains NaN/inf')
    c6 = c6.reshape(6, 6)
    idx = [0, 1, 5]
    cov = c6[np.ix_(idx, idx)]
    cov = 0.5 * (cov + cov.T)
    if np.any(np.diag(cov) < 0) or np.linalg.eigvalsh(cov[:2, :2]).min() < -1e-9:
        raise InputError('covariance', 'initial pose covariance is not positive semi-definite')
    return np.array([p.x, p.y, yaw], dtype=float), cov


def pack_covariance(cov_xy: np.ndarray, var_yaw: float = 0.0) -> list[float]:
    """(2, 2) x/y covariance (+ yaw variance) -> row-major 6x6 list of 36 floats."""
    cov_xy = np.asarray(cov_xy, dtype=float)
    if cov_xy.shape != (2, 2):
        raise ShapeError(f'cov_xy must be (2, 2), got {cov_xy.shape}')
    c = np.zeros((6, 6))
    c[:2, :2] = cov_xy
    c[5, 5] = float(var_yaw)
    return [float(v) for v in c.reshape(-1)]


def unpack_covariance(cov36) -> np.ndarray:
    """Row-major 36-float covariance -> (6, 6) array."""
    c = np.asarray(cov36, dtype=float)
    if c.shape != (36,):
        raise ShapeError(f'covariance must have 36 entries, got {c.shape}')
    return c.reshape(6, 6)


def _pose(x: float, y: float, yaw: float) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = float(x), float(y), 0.0
    p.orientation.z = math.sin(0.5 * yaw)
    p.orientation.w = math.cos(0.5 * yaw)
    return p


def pose_msg(mean_xy: np.ndarray, cov_xy: np.ndarray, yaw: float, var_yaw: float,
             stamp: Time, frame_id: str = 'map') -> PoseWithCovarianceStamped:
    """Estimate -> PoseWithCovarianceStamped (mean_xy (2,), cov_xy (2, 2), yaw rad)."""
    mean_xy = np.asarray(mean_xy, dtype=float)
    if mean_xy.shape != (2,):
        raise ShapeError(f'mean_xy must be (2,), got {mean_xy.shape}')
    msg = PoseWithCovarianceStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.pose.pose = _pose(mean_xy[0], mean_xy[1], float(wrap_angle(yaw)))
    msg.pose.covariance = pack_covariance(cov_xy, var_yaw)
    return msg


def decimate(n: int, max_out: int) -> np.ndarray:
    """Pick the indices of at most ``max_out`` of ``n`` items, evenly spread (deterministic)."""
    if max_out <= 0 or n <= 0:
        return np.zeros(0, dtype=np.int64)
    if n <= max_out:
        return np.arange(n)
    return np.linspace(0, n - 1, max_out).round().astype(np.int64)


def particles_msg(particles: np.ndarray, yaw: float | np.ndarray, stamp: Time,
                  max_out: int, frame_id: str = 'map') -> PoseArray:
    """Convert particles (N, 2) map xy (+ yaw scalar or (N,)) to a PoseArray of <= max_out."""
    particles = np.asarray(particles, dtype=float)
    if particles.ndim != 2 or particles.shape[1] != 2:
        raise ShapeError(f'particles must be (N, 2), got {particles.shape}')
    idx = decimate(len(particles), max_out)
    yaws = np.broadcast_to(np.asarray(yaw, dtype=float), (len(particles),))[idx]
    msg = PoseArray()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.poses = [_pose(x, y, a) for (x, y), a in zip(particles[idx], yaws)]
    return msg


def fix_msg(lat: float, lon: float, alt: float, cov_xy: np.ndarray, stamp: Time,
            frame_id: str = 'map') -> NavSatFix:
    """Geodetic estimate -> NavSatFix with an approximated ENU position covariance."""
    msg = NavSatFix()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.status.status = NavSatStatus.STATUS_FIX
    msg.status.service = 0
    msg.latitude, msg.longitude, msg.altitude = float(lat), float(lon), float(alt)
    c = np.zeros((3, 3))
    c[:2, :2] = np.asarray(cov_xy, dtype=float)
    c[2, 2] = 1e6
    msg.position_covariance = [float(v) for v in c.reshape(-1)]
    msg.position_covariance_type = NavSatFix.COVARIANCE_TYPE_APPROXIMATED
    return msg


def odometry_msg(t: float, x: float, y: float, yaw: float, frame_id: str = 'odom',
                 child_frame_id: str = 'base_link') -> Odometry:
    """(t, x, y, yaw) in the odom frame -> nav_msgs/Odometry (zero covariance)."""
    msg = Odometry()
    msg.header.stamp = sec_to_stamp(t)
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.pose.pose = _pose(x, y, yaw)
    return msg


def imu_msg(t: float, yaw: float, var_yaw: float = 1e-4, frame_id: str = 'base_link') -> Imu:
    """(t, ENU yaw) -> sensor_msgs/Imu with orientation only (REP-145: others unknown)."""
    msg = Imu()
    msg.header.stamp = sec_to_stamp(t)
    msg.header.frame_id = frame_id
    msg.orientation = _pose(0.0, 0.0, yaw).orientation
    msg.orientation_covariance = [0.0] * 8 + [float(var_yaw)]
    msg.angular_velocity_covariance[0] = -1.0
    msg.linear_acceleration_covariance[0] = -1.0
    return msg


def initialpose_msg(x: float, y: float, yaw: float, cov_xy: np.ndarray, var_yaw: float,
                    stamp: Time | None = None,
                    frame_id: str = 'map') -> PoseWithCovarianceStamped:
    """Build an initial pose guess (what RViz's '2D Pose Estimate' sends)."""
    return pose_msg(np.array([x, y]), cov_xy, yaw, var_yaw, stamp or Time(), frame_id)


def map_to_odom(mean_xy, yaw: float, odom_pose) -> tuple[float, float, float]:
    """
    Compute map -> odom (x, y, yaw) from the map -> base_link estimate and odom -> base_link.

    ``T_map_odom = T_map_base * inverse(T_odom_base)`` in 2-D; ``odom_pose = (x, y, yaw)``.
    """
    ox, oy, oyaw = (float(v) for v in odom_pose)
    dyaw = float(wrap_angle(float(yaw) - oyaw))
    c, s = math.cos(dyaw), math.sin(dyaw)
    return (float(mean_xy[0]) - (c * ox - s * oy), float(mean_xy[1]) - (s * ox + c * oy), dyaw)


def map_to_odom_msg(mean_xy, yaw: float, odom_pose, stamp: Time, frame_id: str = 'map',
                    child_frame_id: str = 'odom'):
    """Build the map -> odom ``geometry_msgs/TransformStamped`` (see `map_to_odom`)."""
    from geometry_msgs.msg import TransformStamped
    x, y, a = map_to_odom(mean_xy, yaw, odom_pose)
    msg = TransformStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.child_frame_id = child_frame_id
    msg.transform.translation.x, msg.transform.translation.y = x, y
    msg.transform.rotation.z, msg.transform.rotation.w = math.sin(a / 2), math.cos(a / 2)
    return msg
