"""
The geolocalizer's input side: subscriptions and their callbacks (a mixin of the node).

Each callback counts the message as received, converts and validates it ONCE (`conversions`:
a bad message is rejected with a reason, logged throttled, and never reaches the filter) and
pushes a typed event (`scheduler`) for the filter worker. Images come raw (``sensor_msgs/Image``
on ``image_topic``) or compressed (``sensor_msgs/CompressedImage`` on ``<image_topic>/compressed``,
``image_transport: compressed``); with ``use_camera_info`` the newest ``CameraInfo`` gives the
camera model (K, distortion) the worker undistorts frames with. Headings come from an ``Imu``
orientation, a ``Float64`` compass bearing or a ``MagneticField`` (``heading_source:
magnetometer``; tilt-compensated by the newest ``Imu`` orientation on ``imu_topic`` when
``tilt_compensation`` is on and one has arrived). The camera's mounting yaw on base_link is
``camera_yaw_rad``, or, with ``camera_yaw_from_tf`` and the ``tf2_msgs`` package importable, the
static transform ``base_frame_id`` -> the image's frame on ``/tf_static`` (x forward, or z
forward for a frame named ``*optical*``; one hop only).
"""

from __future__ import annotations

import math
import time

from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.qos import (
    DurabilityPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from sensor_msgs.msg import CameraInfo, CompressedImage, Image, Imu, MagneticField
from std_msgs.msg import Float64

from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes.scheduler import (
    CameraYaw,
    Frame,
    Heading,
    InitialPose,
    Odom,
    ResetBaseline,
)

INPUT_QOS = QoSProfile(depth=1000)   # reliable inputs: a burst waits here instead of being lost
TF_STATIC_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.TRANSIENT_LOCAL)


def _tf_message_class():
    try:
        from tf2_msgs.msg import TFMessage
    except ImportError:
        return None
    return TFMessage


def mounting_yaw(rotation, child_frame: str) -> float:
    """Yaw (rad) in the parent of a camera frame's viewing axis (z if ``*optical*``, else x)."""
    x, y, z, w = rotation.x, rotation.y, rotation.z, rotation.w
    if 'optical' in child_frame:     # third column of R: the z axis
        ax, ay = 2.0 * (x * z + w * y), 2.0 * (y * z - w * x)
    else:                            # first column of R: the x axis
        ax, ay = 1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y + w * z)
    return math.atan2(ay, ax)


class InputSubscriptions:
    """Mixin of `Geolocalizer`: creates the input subscriptions and handles their messages."""

    def _subscribe_inputs(self, cfg) -> None:
        """Create the subscriptions ``cfg`` (a `GeolocalizerConfig`) asks for."""
        def sub(msg_type, topic, cb, qos=INPUT_QOS):
            s = self.create_subscription(msg_type, topic, cb, qos)
            self._entities.append(('subscription', s))

        self._camera = None           # CameraModel from the newest valid CameraInfo
        self._narrow_warned = False
        self._orientation = None      # newest Imu quaternion (tilt compensation)
        self._tf_yaws: dict[str, float] = {}
        self._camera_yaw_sent = cfg.camera_yaw_rad
        self._mail.push(CameraYaw(cfg.camera_yaw_rad, None))
        if cfg.image_transport == 'compressed':
            sub(CompressedImage, f'{cfg.image_topic}/compressed', self._on_compressed,
                qos_profile_sensor_data)
        else:
            sub(Image, cfg.image_topic, self._on_image, qos_profile_sensor_data)
        if cfg.use_camera_info:
            sub(CameraInfo, cfg.camera_info_topic, self._on_camera_info, qos_profile_sensor_data)
        sub(Odometry, cfg.odom_topic, self._on_odom)
        if cfg.heading_source == 'imu':
            sub(Imu, cfg.imu_topic, self._on_imu)
        elif cfg.heading_source == 'compass':
            sub(Float64, cfg.compass_topic, self._on_compass)
        else:
            sub(MagneticField, cfg.magnetometer_topic, self._on_magnetic)
            if cfg.tilt_compensation:
                sub(Imu, cfg.imu_topic, self._on_imu_orientation)
        sub(PoseWithCovarianceStamped, cfg.initialpose_topic, self._on_initialpose)
        tf_cls = _tf_message_class() if cfg.camera_yaw_from_tf else None
        if tf_cls is not None:
            sub(tf_cls, cfg.tf_static_topic, self._on_tf_static, TF_STATIC_QOS)

    # ------------------------------------------------------------------ accounting
    def _reject(self, kind: str, reason: str, detail: str = '') -> None:
        n = self.health.reject(kind, reason)
        if self._throttle.ready(f'{kind}.{reason}'):
            self.get_logger().warning(f'rejected {kind} ({reason}, {n} so far): {detail}')

    def _accept(self, kind: str) -> bool:
        self.health.receive(kind)
        if not self._active:
            self._reject(kind, 'inactive', 'node is not active')
            return False
        return True

    def _push(self, event) -> None:
        dropped = self._mail.push(event)
        if dropped is not None and dropped.kind is not None:
            self._reject(dropped.kind, 'queue_full', 'the filter worker fell behind')

    # ------------------------------------------------------------------ camera
    def _on_image(self, msg: Image) -> None:
        self._frame(msg, cv.image_from_msg)

    def _on_compressed(self, msg: CompressedImage) -> None:
        self._frame(msg, cv.compressed_image_from_msg)

    def _frame(self, msg, convert) -> None:
        received = time.monotonic()
        if not self._accept('image'):
            return
        try:
            t = cv.stamp_to_sec(msg.header.stamp)
            rgb = convert(msg)
        except cv.InputError as exc:
            return self._reject('image', exc.reason, str(exc))
        cam = self._camera
        if cam is not None and cam.size != (rgb.shape[1], rgb.shape[0]):
            return self._reject('image', 'camera_info_size', f'image {rgb.shape[1]}x'
                                f'{rgb.shape[0]}, camera_info {cam.size[0]}x{cam.size[1]}')
        yaw = self._tf_yaws.get(msg.header.frame_id.lstrip('/'))
        if yaw is not None and yaw != self._camera_yaw_sent:
            self._camera_yaw_sent = yaw
            self._push(CameraYaw(yaw, None))
            self.get_logger().info(f'camera mounting yaw {yaw:.4f} rad from /tf_static '
                                   f'({self.cfg.base_frame_id} -> {msg.header.frame_id})')
        self._last_image_t = t
        if self._mail.put_frame(Frame(rgb, cam, t, received)) is not None:
            self.health.supersede('image')

    def _on_camera_info(self, msg: CameraInfo) -> None:
        if not self._accept('camera_info'):
            return
        try:
            cam = cv.camera_model_from_msg(msg)
        except cv.InputError as exc:
            return self._reject('camera_info', exc.reason, str(exc))
        if cam != self._camera:
            self._camera = cam
            if cam.narrow and not self._narrow_warned:
                self._narrow_warned = True
                self.get_logger().warning(
                    f'camera HFOV {cam.hfov_deg:.1f} deg < 60 deg: the network crop is '
                    f'{self.localizer.model.cfg.ground_hfov_deg:.0f} deg wide, its sides are '
                    'filled by repeating the image edges and localization degrades')
        self.health.use('camera_info')

    def _on_tf_static(self, msg) -> None:
        if not self._accept('tf_static'):
            return
        base, found = self.cfg.base_frame_id.lstrip('/'), False
        for tr in msg.transforms:
            q = tr.transform.rotation
            if tr.header.frame_id.lstrip('/') != base or not all(
                    map(math.isfinite, (q.x, q.y, q.z, q.w))):
                continue
            self._tf_yaws[tr.child_frame_id.lstrip('/')] = mounting_yaw(q, tr.child_frame_id)
            found = True
        if found:
            self.health.use('tf_static')
        else:
            self.health.skip('tf_static', 'no_base_transform')

    # ------------------------------------------------------------------ motion and heading
    def _check_time(self, kind: str, t: float) -> bool:
        """Detect time running backwards: a big jump resets the motion baseline."""
        last = self._last_odom_t
        if last is not None and t < last:
            if last - t > self.cfg.time_jump_tolerance_s:
                self.health.time_jumps += 1
                self._push(ResetBaseline())
                self._reject(kind, 'time_jump', f'stamp {t:.3f} s < previous {last:.3f} s: '
                             'reset the motion baseline (bag looped?)')
                self._last_odom_t = t
            else:
                self._reject(kind, 'out_of_order', f'stamp {t:.3f} s < previous {last:.3f} s')
            return False
        return True

    def _on_odom(self, msg: Odometry) -> None:
        if not self._accept('odom'):
            return
        try:
            t, x, y, yaw = cv.odometry_from_msg(msg)
        except cv.InputError as exc:
            return self._reject('odom', exc.reason, str(exc))
        if self._check_time('odom', t):
            self._last_odom_t = t
            self._push(Odom(t, x, y, yaw))

    def _on_imu(self, msg: Imu) -> None:
        if not self._accept('imu'):
            return
        try:
            t, yaw = cv.imu_yaw_from_msg(msg)
        except cv.InputError as exc:
            return self._reject('imu', exc.reason, str(exc))
        self._push(Heading(t, yaw, 'imu'))

    def _on_imu_orientation(self, msg: Imu) -> None:
        if not self._accept('imu'):
            return
        try:
            _, self._orientation = cv.imu_orientation_from_msg(msg)
        except cv.InputError as exc:
            return self._reject('imu', exc.reason, str(exc))
        self.health.use('imu')

    def _on_magnetic(self, msg: MagneticField) -> None:
        if not self._accept('magnetometer'):
            return
        try:
            t, yaw = cv.magnetic_yaw_from_msg(msg, self.cfg.magnetic_declination_rad,
                                              self._orientation)
        except cv.InputError as exc:
            return self._reject('magnetometer', exc.reason, str(exc))
        self._push(Heading(t, yaw, 'magnetometer'))

    def _on_compass(self, msg: Float64) -> None:
        if not self._accept('compass'):
            return
        try:
            yaw = cv.compass_yaw(msg.data, self.cfg.compass_units,
                                 self.cfg.magnetic_declination_rad)
        except cv.InputError as exc:
            return self._reject('compass', exc.reason, str(exc))
        # Float64 has no stamp: use the newest odometry (else image) stamp as its time.
        t = self._last_odom_t if self._last_odom_t is not None else (self._last_image_t or 0.0)
        self._push(Heading(t, yaw, 'compass'))

    def _on_initialpose(self, msg: PoseWithCovarianceStamped) -> None:
        if not self._accept('initialpose'):
            return
        try:
            mean, cov = cv.pose_covariance_from_msg(msg, self.cfg.global_frame_id)
        except cv.InputError as exc:
            return self._reject('initialpose', exc.reason, str(exc))
        self.get_logger().info(f'initial pose ({mean[0]:.1f}, {mean[1]:.1f}) received')
        self._push(InitialPose(mean, cov))
