"""
Write simulated drives as rosbag2 (version 9; mcap by default, sqlite3 on request) with rosbags.

Messages are built from the ROS 2 Jazzy type store of ``rosbags`` (pure Python, no ROS needed)
and serialized as CDR. Topics, types and frames (see ``TOPICS``):

==========================  ==============================  ==================================
topic                       type                            frame
==========================  ==============================  ==================================
/camera/image_raw           sensor_msgs/msg/Image (rgb8)    camera
/camera/camera_info         sensor_msgs/msg/CameraInfo      camera
/odom                       nav_msgs/msg/Odometry           odom -> child base_link
/imu/data                   sensor_msgs/msg/Imu             base_link
/compass/bearing_deg        std_msgs/msg/Float64            (none; deg, 0 = north, clockwise)
/ground_truth/pose          geometry_msgs/msg/PoseStamped   map
/ground_truth/fix           sensor_msgs/msg/NavSatFix       base_link
==========================  ==============================  ==================================

The *robot* style (``style='robot'``, see ``ROBOT_TOPICS``) records what a real robot's bag holds:

==================================  ==============================  ===========================
topic                               type                            frame
==================================  ==============================  ===========================
/front_camera/image_raw/compressed  sensor_msgs/msg/CompressedImage front_camera (JPEG)
/front_camera/camera_info           sensor_msgs/msg/CameraInfo      front_camera (plumb_bob D)
/wheel/odometry                     nav_msgs/msg/Odometry           odom -> child base_link
/imu/data                           sensor_msgs/msg/Imu             base_link
/imu/mag                            sensor_msgs/msg/MagneticField   base_link (Tesla)
/gps/fix                            sensor_msgs/msg/NavSatFix       gps (noisy, ENU covariance)
/tf_static                          tf2_msgs/msg/TFMessage          base_link -> front_camera
/ground_truth/pose                  geometry_msgs/msg/PoseStamped   map
==================================  ==============================  ===========================

Covariances are row-major 6x6 (x, y, z, roll, pitch, yaw) or 3x3; per REP-145 the IMU's unknown
angular velocity and linear acceleration have ``covariance[0] = -1``. Writer methods name a
*role* (``image``, ``odom``, ``fix``, ...); ``ROLES[style]`` maps each role to its topic.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Self

import numpy as np
from rosbags.interfaces import (
    Qos,
    QosDurability,
    QosHistory,
    QosLiveliness,
    QosReliability,
    QosTime,
)
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from rewag_ros.base.errors import BagError, ShapeError
from rewag_ros.base.frames import pose_cov_6x6, yaw_to_quaternion

TOPICS: dict[str, str] = {
    '/camera/image_raw': 'sensor_msgs/msg/Image',
    '/camera/camera_info': 'sensor_msgs/msg/CameraInfo',
    '/odom': 'nav_msgs/msg/Odometry',
    '/imu/data': 'sensor_msgs/msg/Imu',
    '/compass/bearing_deg': 'std_msgs/msg/Float64',
    '/ground_truth/pose': 'geometry_msgs/msg/PoseStamped',
    '/ground_truth/fix': 'sensor_msgs/msg/NavSatFix',
}
ROBOT_TOPICS: dict[str, str] = {
    '/front_camera/image_raw/compressed': 'sensor_msgs/msg/CompressedImage',
    '/front_camera/camera_info': 'sensor_msgs/msg/CameraInfo',
    '/wheel/odometry': 'nav_msgs/msg/Odometry',
    '/imu/data': 'sensor_msgs/msg/Imu',
    '/imu/mag': 'sensor_msgs/msg/MagneticField',
    '/gps/fix': 'sensor_msgs/msg/NavSatFix',
    '/tf_static': 'tf2_msgs/msg/TFMessage',
    '/ground_truth/pose': 'geometry_msgs/msg/PoseStamped',
}
ROLES: dict[str, dict[str, str]] = {
    'raw': {'image': '/camera/image_raw', 'camera_info': '/camera/camera_info', 'odom': '/odom',
            'imu': '/imu/data', 'compass': '/compass/bearing_deg',
            'gt_pose': '/ground_truth/pose', 'fix': '/ground_truth/fix'},
    'robot': {'image': '/front_camera/image_raw/compressed',
              'camera_info': '/front_camera/camera_info', 'odom': '/wheel/odometry',
              'imu': '/imu/data', 'magnetometer': '/imu/mag', 'fix': '/gps/fix',
              'tf_static': '/tf_static', 'gt_pose': '/ground_truth/pose'},
}
STYLE_TOPICS: dict[str, dict[str, str]] = {'raw': TOPICS, 'robot': ROBOT_TOPICS}
JPEG_FORMAT = 'rgb8; jpeg compressed bgr8'   # what image_transport's compressed plugin writes
CAMERA_FRAME = 'camera'
ROBOT_CAMERA_FRAME = 'front_camera'
GPS_FRAME = 'gps'
ODOM_FRAME = 'odom'
BASE_FRAME = 'base_link'
MAP_FRAME = 'map'
STORAGES: dict[str, StoragePlugin] = {'mcap': StoragePlugin.MCAP,
                                      'sqlite3': StoragePlugin.SQLITE3}
BAG_VERSION = 9
# How ros2 bag record stores a /tf_static publisher: reliable, transient local, keep last 1.
LATCHED_QOS = Qos(QosHistory.KEEP_LAST, 1, QosReliability.RELIABLE, QosDurability.TRANSIENT_LOCAL,
                  QosTime(0, 0), QosTime(0, 0), QosLiveliness.AUTOMATIC, QosTime(0, 0), False)


def typestore():
    """Return the ROS 2 Jazzy type store used for every message the simulator writes."""
    return get_typestore(Stores.ROS2_JAZZY)


class DriveBagWriter:
    """
    Context manager writing the drive topics; timestamps are integer nanoseconds.

    ``custom_data`` (str -> str) goes into the bag's metadata.yaml. On an exception inside the
    ``with`` block the partial bag directory is removed.
    """

    def __init__(self, path: str | Path, storage: str = 'mcap',
                 custom_data: dict[str, str] | None = None, geo: bool = True,
                 style: str = 'raw'):
        """Prepare a writer for ``path`` (must not exist); ``geo`` adds the fix topic."""
        if storage not in STORAGES:
            raise BagError(f'unknown bag storage {storage!r}; valid choices: '
                           f'{", ".join(sorted(STORAGES))}')
        if style not in STYLE_TOPICS:
            raise BagError(f'unknown bag style {style!r}; valid choices: raw, robot')
        self.style = style
        self.topics = STYLE_TOPICS[style]
        self.roles = ROLES[style]
        self.camera_frame = CAMERA_FRAME if style == 'raw' else ROBOT_CAMERA_FRAME
        self.path = Path(path)
        if self.path.exists():
            raise BagError(f'{self.path} exists already; choose a new --out or remove it')
        self.storage = storage
        self.custom_data = dict(custom_data or {})
        self.geo = geo
        self.ts = typestore()
        self._writer: Writer | None = None
        self._conns: dict = {}

    def __enter__(self) -> Self:
        """Open the bag and register all topics."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._writer = Writer(self.path, version=BAG_VERSION,
                              storage_plugin=STORAGES[self.storage])
        for key, value in self.custom_data.items():
            self._writer.set_custom_data(key, value)
        self._writer.open()
        for topic, msgtype in self.topics.items():
            if topic == self.roles['fix'] and not self.geo:
                continue
            qos = (LATCHED_QOS,) if topic == self.roles.get('tf_static') else ()
            self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=self.ts,
                                                             offered_qos_profiles=qos)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        """Close the bag (metadata.yaml), or remove it when the block raised."""
        assert self._writer is not None
        if exc_type is None:
            self._writer.close()
        else:
            try:
                self._writer.abort()
            finally:
                shutil.rmtree(self.path, ignore_errors=True)
        self._writer = None

    # -- message helpers --------------------------------------------------------------------
    def _header(self, t_ns: int, frame_id: str):
        t = self.ts.types
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        return t['std_msgs/msg/Header'](stamp=t['builtin_interfaces/msg/Time'](sec=sec,
                                                                               nanosec=nsec),
                                        frame_id=frame_id)

    def _write(self, role: str, t_ns: int, msg) -> None:
        if self._writer is None:
            raise BagError('DriveBagWriter used outside its with-block')
        if role not in self.roles:
            raise BagError(f'a {self.style}-style bag has no {role} topic')
        topic = self.roles[role]
        data = self.ts.serialize_cdr(msg, self.topics[topic])
        self._writer.write(self._conns[topic], int(t_ns), data)

    def _pose(self, x: float, y: float, yaw: float):
        t = self.ts.types
        q = yaw_to_quaternion(float(yaw))
        return t['geometry_msgs/msg/Pose'](
            position=t['geometry_msgs/msg/Point'](x=float(x), y=float(y), z=0.0),
            orientation=t['geometry_msgs/msg/Quaternion'](x=float(q[0]), y=float(q[1]),
                                                          z=float(q[2]), w=float(q[3])))

    def write_image(self, t_ns: int, image: np.ndarray) -> None:
        """``image (H, W, 3) uint8`` RGB -> raw Image (rgb8, step = 3 W)."""
        image = np.ascontiguousarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ShapeError(f'image must be (H, W, 3) uint8, got {image.shape} {image.dtype}')
        h, w = image.shape[:2]
        msg = self.ts.types['sensor_msgs/msg/Image'](
            header=self._header(t_ns, self.camera_frame), height=h, width=w, encoding='rgb8',
            is_bigendian=0, step=3 * w, data=image.reshape(-1))
        self._write('image', t_ns, msg)

    def write_compressed_image(self, t_ns: int, image: np.ndarray, quality: int = 90) -> None:
        """``image (H, W, 3) uint8`` RGB -> JPEG CompressedImage (image_transport's format)."""
        import cv2

        image = np.ascontiguousarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ShapeError(f'image must be (H, W, 3) uint8, got {image.shape} {image.dtype}')
        ok, buf = cv2.imencode('.jpg', image[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY,
                                                           int(quality)])
        if not ok:
            raise BagError('OpenCV could not JPEG-encode a frame')
        msg = self.ts.types['sensor_msgs/msg/CompressedImage'](
            header=self._header(t_ns, self.camera_frame), format=JPEG_FORMAT,
            data=np.asarray(buf, np.uint8).reshape(-1))
        self._write('image', t_ns, msg)

    def write_camera_info(self, t_ns: int, K: np.ndarray, width: int, height: int,
                          D: np.ndarray | None = None, model: str = 'plumb_bob') -> None:
        """Intrinsics ``K (3, 3)`` and distortion ``D (n,)`` (default none) -> CameraInfo."""
        K = np.asarray(K, dtype=float)
        if K.shape != (3, 3):
            raise ShapeError(f'K must be (3, 3), got {K.shape}')
        D = np.zeros(5) if D is None else np.asarray(D, dtype=float).reshape(-1)
        t = self.ts.types
        P = np.zeros((3, 4))
        P[:, :3] = K
        msg = t['sensor_msgs/msg/CameraInfo'](
            header=self._header(t_ns, self.camera_frame), height=int(height), width=int(width),
            distortion_model=model, d=D, k=K.reshape(-1),
            r=np.eye(3).reshape(-1), p=P.reshape(-1), binning_x=0, binning_y=0,
            roi=t['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0,
                                                      width=0, do_rectify=False))
        self._write('camera_info', t_ns, msg)

    def write_odom(self, t_ns: int, pose: np.ndarray, pose_cov: np.ndarray,
                   twist: np.ndarray, twist_cov: np.ndarray) -> None:
        """Odom pose ``(3,)`` (x, y, yaw) + cov ``(3, 3)``, twist ``(3,)`` + cov -> odometry."""
        t = self.ts.types
        pose, twist = np.asarray(pose, float), np.asarray(twist, float)
        if pose.shape != (3,) or twist.shape != (3,):
            raise ShapeError(f'odom pose and twist must be (3,), got {pose.shape}, {twist.shape}')
        tw = t['geometry_msgs/msg/Twist'](
            linear=t['geometry_msgs/msg/Vector3'](x=twist[0], y=twist[1], z=0.0),
            angular=t['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=twist[2]))
        msg = t['nav_msgs/msg/Odometry'](
            header=self._header(t_ns, ODOM_FRAME), child_frame_id=BASE_FRAME,
            pose=t['geometry_msgs/msg/PoseWithCovariance'](
                pose=self._pose(*pose), covariance=pose_cov_6x6(pose_cov).reshape(-1)),
            twist=t['geometry_msgs/msg/TwistWithCovariance'](
                twist=tw, covariance=pose_cov_6x6(twist_cov).reshape(-1)))
        self._write('odom', t_ns, msg)

    def write_imu(self, t_ns: int, yaw: float, yaw_variance: float) -> None:
        """Heading as ENU yaw -> /imu/data orientation; rates/accelerations unknown (REP-145)."""
        t = self.ts.types
        q = yaw_to_quaternion(float(yaw))
        unknown = np.zeros(9)
        unknown[0] = -1.0
        zero = t['geometry_msgs/msg/Vector3'](x=0.0, y=0.0, z=0.0)
        msg = t['sensor_msgs/msg/Imu'](
            header=self._header(t_ns, BASE_FRAME),
            orientation=t['geometry_msgs/msg/Quaternion'](x=float(q[0]), y=float(q[1]),
                                                          z=float(q[2]), w=float(q[3])),
            orientation_covariance=np.diag([1e-6, 1e-6, float(yaw_variance)]).reshape(-1),
            angular_velocity=zero, angular_velocity_covariance=unknown.copy(),
            linear_acceleration=zero, linear_acceleration_covariance=unknown.copy())
        self._write('imu', t_ns, msg)

    def write_compass(self, t_ns: int, bearing_deg: float) -> None:
        """Bearing in degrees (0 = north, clockwise) -> /compass/bearing_deg."""
        self._write('compass', t_ns,
                    self.ts.types['std_msgs/msg/Float64'](data=float(bearing_deg)))

    def write_ground_truth(self, t_ns: int, x: float, y: float, yaw: float) -> None:
        """Write the true base_link pose in the map frame to /ground_truth/pose."""
        msg = self.ts.types['geometry_msgs/msg/PoseStamped'](
            header=self._header(t_ns, MAP_FRAME), pose=self._pose(x, y, yaw))
        self._write('gt_pose', t_ns, msg)

    def write_fix(self, t_ns: int, lat: float, lon: float, alt: float,
                  enu_var: tuple[float, float, float] = (1e-6, 1e-6, 1e-6)) -> None:
        """Geodetic position -> the fix topic, covariance diagonal-known ``enu_var`` (m^2, ENU)."""
        t = self.ts.types
        fix = t['sensor_msgs/msg/NavSatFix']
        status = t['sensor_msgs/msg/NavSatStatus']
        frame = BASE_FRAME if self.style == 'raw' else GPS_FRAME
        msg = fix(header=self._header(t_ns, frame),
                  status=status(status=status.STATUS_FIX, service=status.SERVICE_GPS),
                  latitude=float(lat), longitude=float(lon), altitude=float(alt),
                  position_covariance=np.diag(np.asarray(enu_var, float)).reshape(-1),
                  position_covariance_type=fix.COVARIANCE_TYPE_DIAGONAL_KNOWN)
        self._write('fix', t_ns, msg)

    def write_magnetic_field(self, t_ns: int, field: np.ndarray, variance_t2: float) -> None:
        """Field ``(3,)`` in Tesla (base_link axes) -> the magnetometer topic."""
        t = self.ts.types
        field = np.asarray(field, float)
        if field.shape != (3,):
            raise ShapeError(f'magnetic field must be (3,), got {field.shape}')
        msg = t['sensor_msgs/msg/MagneticField'](
            header=self._header(t_ns, BASE_FRAME),
            magnetic_field=t['geometry_msgs/msg/Vector3'](x=field[0], y=field[1], z=field[2]),
            magnetic_field_covariance=np.eye(3).reshape(-1) * float(variance_t2))
        self._write('magnetometer', t_ns, msg)

    def write_tf_static(self, t_ns: int, child: str, xyz: tuple[float, float, float],
                        yaw: float, parent: str = BASE_FRAME) -> None:
        """One static transform ``parent -> child`` (translation, yaw about z) -> /tf_static."""
        t = self.ts.types
        q = yaw_to_quaternion(float(yaw))
        tf = t['geometry_msgs/msg/TransformStamped'](
            header=self._header(t_ns, parent), child_frame_id=child,
            transform=t['geometry_msgs/msg/Transform'](
                translation=t['geometry_msgs/msg/Vector3'](x=float(xyz[0]), y=float(xyz[1]),
                                                           z=float(xyz[2])),
                rotation=t['geometry_msgs/msg/Quaternion'](x=float(q[0]), y=float(q[1]),
                                                           z=float(q[2]), w=float(q[3]))))
        self._write('tf_static', t_ns, t['tf2_msgs/msg/TFMessage'](transforms=[tf]))
