"""
ROS-free reader of drive bags (rosbag2 mcap or sqlite3) into numpy arrays, one set per topic.

API::

    from rewag_ros.io.bag_reader import read_drive, iter_frames
    bag = read_drive('drive_bag')            # load_images=False skips the pixels
    bag.frame_t        (F,)   float64 s      header stamps of /camera/image_raw
    bag.frames         (F, H, W, 3) uint8    RGB images (None when load_images=False)
    bag.K              (3, 3) float64        intrinsics from /camera/camera_info (first message)
    bag.image_size     (width, height)
    bag.odom_t         (M,)                  /odom stamps
    bag.odom_pose      (M, 3)                (x, y, yaw) in the odom frame (yaw from quaternion)
    bag.odom_pose_cov  (M, 3, 3)             (x, y, yaw) block of the 6x6 pose covariance
    bag.odom_twist     (M, 3)                body (vx, vy, wz)
    bag.imu_t, bag.imu_yaw (M,), bag.imu_yaw_var (M,)   /imu/data heading as ENU yaw (rad)
    bag.compass_t, bag.compass_bearing_deg (M,)         /compass/bearing_deg
    bag.gt_t, bag.gt_pose (M, 3)             /ground_truth/pose (x, y, yaw) in the map frame
    bag.fix_t, bag.fix_llh (M, 3)            /ground_truth/fix (lat, lon, alt); empty if absent
    bag.fix_var        (M, 3)                its ENU variances (m^2; NaN when unknown)
    bag.mag_t, bag.mag_field (M, 3)          magnetometer (T, base_link); empty if absent
    bag.D, bag.distortion_model              CameraInfo distortion (first message)
    bag.static_tf      {child: (parent, (x, y, z), yaw)} from /tf_static (TFMessage)
    bag.roles          {role: topic} that was read (see `BagTopics`)
    bag.frame_ids      {topic: header.frame_id}, plus '/odom child' -> child_frame_id
    bag.topics         {topic: msgtype} as stored in the bag
    bag.config         the resolved drive + world config (sidecar rewag_drive.yaml, else the
                       bag's custom_data 'rewag_drive'), {} if neither exists
    bag.t0             first message time (s); all stamps are absolute header times in seconds

    bag.gt_at(t) -> (K, 3)  ground truth interpolated at times t (yaw interpolated unwrapped)
    for t, image, K in iter_frames('drive_bag'): ...   # streams frames without holding them all
    for t, image, cam in iter_frames(bag, info=True): ...  # cam: CameraInfo (K, D, model, size)

Topics: every input has a *role* (image, camera_info, odom, imu, compass, magnetometer,
gt_pose, fix, tf_static). `BagTopics` names the topic of each; an empty name means "auto": the
raw-style topic (``ROLES['raw']`` of `rewag_ros.io.bag_writer`) if the bag has it, else the
robot-style one (``ROLES['robot']``). The image role may be ``sensor_msgs/Image`` (rgb8, bgr8 or
mono8) or ``sensor_msgs/CompressedImage`` (JPEG/PNG, decoded by `rewag_ros.io.camera_model`);
all are returned as RGB. The image, camera_info and odom roles are required (`BagError` naming
the missing topic); a role whose topic the bag lacks is read as empty arrays, a topic named
explicitly that the bag lacks is an error, and so is a topic of an unexpected message type.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import NamedTuple

import numpy as np
import yaml
from rosbags.rosbag2 import Reader

from rewag_ros.base.config import param
from rewag_ros.base.errors import BagError
from rewag_ros.base.frames import quaternion_to_yaw, wrap_angle
from rewag_ros.io.bag_writer import ROLES, typestore

SIDECAR_NAME = 'rewag_drive.yaml'
REQUIRED_ROLES = ('image', 'camera_info', 'odom')
ROLE_TYPES: dict[str, tuple[str, ...]] = {
    'image': ('sensor_msgs/msg/Image', 'sensor_msgs/msg/CompressedImage'),
    'camera_info': ('sensor_msgs/msg/CameraInfo',),
    'odom': ('nav_msgs/msg/Odometry',),
    'imu': ('sensor_msgs/msg/Imu',),
    'compass': ('std_msgs/msg/Float64',),
    'magnetometer': ('sensor_msgs/msg/MagneticField',),
    'gt_pose': ('geometry_msgs/msg/PoseStamped',),
    'fix': ('sensor_msgs/msg/NavSatFix',),
    'tf_static': ('tf2_msgs/msg/TFMessage',),
}


@dataclass(frozen=True)
class BagTopics:
    """The topic of each input role; empty: auto (raw-style name if present, else robot-style)."""

    image: str = param('', 'camera topic: sensor_msgs/Image or sensor_msgs/CompressedImage')
    camera_info: str = param('', 'sensor_msgs/CameraInfo topic of the camera')
    odom: str = param('', 'nav_msgs/Odometry topic (odom -> base_link)')
    imu: str = param('', 'sensor_msgs/Imu topic (its orientation is a heading)')
    compass: str = param('', 'std_msgs/Float64 compass bearing topic (deg, 0 = north)')
    magnetometer: str = param('', 'sensor_msgs/MagneticField topic (T, base_link)')
    gt_pose: str = param('', 'geometry_msgs/PoseStamped ground-truth topic (map frame)')
    fix: str = param('', 'sensor_msgs/NavSatFix topic')
    tf_static: str = param('', 'tf2_msgs/TFMessage topic of the static transforms')

    def resolve(self, stored: dict[str, str], where: object = 'bag') -> dict[str, str]:
        """``{role: topic}`` for the bag's ``{topic: msgtype}``; roles it lacks are left out."""
        out: dict[str, str] = {}
        for f in fields(self):
            role, given = f.name, getattr(self, f.name)
            if given:
                topic = given if given.startswith('/') else '/' + given
                if topic not in stored:
                    raise BagError(f'{where}: no topic {topic} (given as the {role} topic); the '
                                   f'bag has {sorted(stored)}')
            else:
                topic = next((ROLES[s][role] for s in ('raw', 'robot')
                              if role in ROLES[s] and ROLES[s][role] in stored), '')
                if not topic:
                    continue
            if stored[topic] not in ROLE_TYPES[role]:
                raise BagError(f'{where}: {topic} is {stored[topic]}, but the {role} topic must '
                               f'be {" or ".join(ROLE_TYPES[role])}')
            out[role] = topic
        missing = [r for r in REQUIRED_ROLES if r not in out]
        if missing:
            raise BagError(f'{where} lacks the {", ".join(missing)} topic(s) (default names '
                           f'{[ROLES["raw"][r] for r in missing]} or '
                           f'{[ROLES["robot"][r] for r in missing]}; name others with the topic '
                           f'options); it has {sorted(stored)}')
        return out


class CameraInfo(NamedTuple):
    """A CameraInfo's calibration: ``K (3, 3)``, ``D (n,)``, distortion model, (width, height)."""

    K: np.ndarray
    D: np.ndarray
    distortion_model: str
    size: tuple[int, int]


@dataclass(frozen=True)
class DriveBag:
    """Arrays of one drive bag (see the module docstring for every field)."""

    path: Path
    topics: dict
    frame_t: np.ndarray
    frames: np.ndarray | None
    K: np.ndarray
    image_size: tuple
    odom_t: np.ndarray
    odom_pose: np.ndarray
    odom_pose_cov: np.ndarray
    odom_twist: np.ndarray
    imu_t: np.ndarray
    imu_yaw: np.ndarray
    imu_yaw_var: np.ndarray
    compass_t: np.ndarray
    compass_bearing_deg: np.ndarray
    gt_t: np.ndarray
    gt_pose: np.ndarray
    fix_t: np.ndarray
    fix_llh: np.ndarray
    frame_ids: dict = field(default_factory=dict)
    config: dict = field(default_factory=dict)
    fix_var: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    mag_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mag_field: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    imu_quat: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    D: np.ndarray = field(default_factory=lambda: np.zeros(0))
    distortion_model: str = ''
    static_tf: dict = field(default_factory=dict)
    roles: dict = field(default_factory=dict)

    @property
    def t0(self) -> float:
        """Earliest stamp of any topic (s)."""
        stamps = [a[0] for a in (self.frame_t, self.odom_t, self.gt_t) if len(a)]
        return float(min(stamps)) if stamps else 0.0

    @property
    def camera(self) -> CameraInfo:
        """Return the first CameraInfo's calibration."""
        return CameraInfo(self.K, self.D, self.distortion_model, tuple(self.image_size))

    def camera_yaw(self, base_frame: str = 'base_link') -> float | None:
        """Yaw (rad) of the image frame in ``base_frame`` from /tf_static; None if not given."""
        tf = self.static_tf.get(self.frame_ids.get(self.roles.get('image', ''), ''))
        return float(tf[2]) if tf is not None and tf[0] == base_frame else None

    def gt_at(self, t) -> np.ndarray:
        """Ground truth (x, y, yaw) ``(K, 3)`` interpolated at stamps ``t (K,)`` (seconds)."""
        if not len(self.gt_t):
            raise BagError(f'{self.path}: no ground-truth pose topic (/ground_truth/pose)')
        t = np.atleast_1d(np.asarray(t, dtype=float))
        yaw = np.unwrap(self.gt_pose[:, 2])
        return np.column_stack([np.interp(t, self.gt_t, self.gt_pose[:, 0]),
                                np.interp(t, self.gt_t, self.gt_pose[:, 1]),
                                wrap_angle(np.interp(t, self.gt_t, yaw))])


def _stamp(header) -> float:
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def _yaw(q) -> float:
    return float(quaternion_to_yaw(q.x, q.y, q.z, q.w))


def _image_rgb(msg) -> np.ndarray:
    if hasattr(msg, 'format'):   # sensor_msgs/CompressedImage
        from rewag_ros.io.camera_model import decode_image
        return decode_image(msg.data)
    h, w = int(msg.height), int(msg.width)
    data = np.asarray(msg.data, dtype=np.uint8)
    channels = {'rgb8': 3, 'bgr8': 3, 'mono8': 1}
    if msg.encoding not in channels:
        raise BagError(f'unsupported image encoding {msg.encoding!r}; expected rgb8, bgr8, mono8')
    c = channels[msg.encoding]
    img = data.reshape(h, int(msg.step))[:, :w * c].reshape(h, w, c)
    if msg.encoding == 'bgr8':
        img = img[:, :, ::-1]
    if c == 1:
        img = np.repeat(img, 3, axis=2)
    return np.ascontiguousarray(img)


def _camera_info(msg) -> CameraInfo:
    return CameraInfo(np.asarray(msg.k, dtype=float).reshape(3, 3),
                      np.asarray(msg.d, dtype=float).reshape(-1), str(msg.distortion_model),
                      (int(msg.width), int(msg.height)))


def _open(path: Path) -> Reader:
    if not (path / 'metadata.yaml').is_file():
        raise BagError(f'{path} is not a rosbag2 directory (no metadata.yaml)')
    try:
        reader = Reader(path)
        reader.open()
    except Exception as exc:  # rosbags raises its own hierarchy; report it as ours
        raise BagError(f'cannot open bag {path}: {exc}') from exc
    return reader


def _config(path: Path) -> dict:
    sidecar = path / SIDECAR_NAME
    if sidecar.is_file():
        return yaml.safe_load(sidecar.read_text()) or {}
    meta = yaml.safe_load((path / 'metadata.yaml').read_text()) or {}
    custom = meta.get('rosbag2_bagfile_information', {}).get('custom_data') or {}
    if 'rewag_drive' in custom:
        return yaml.safe_load(custom['rewag_drive']) or {}
    return {}


def stored_topics(path: str | Path) -> dict[str, str]:
    """``{topic: msgtype}`` of the bag at ``path``."""
    reader = _open(Path(path))
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def iter_frames(path: str | Path, topics: BagTopics | None = None, info: bool = False,
                rejected: list | None = None) -> Iterator[tuple[float, np.ndarray, object]]:
    """
    Yield ``(t, image (H, W, 3) uint8 RGB, K (3, 3) or None)`` in time order.

    With ``info=True`` the third item is the latest `CameraInfo` (or None). A frame that cannot
    be decoded raises `BagError`, or, when a ``rejected`` list is given, is skipped and
    ``(t, reason)`` appended to it.
    """
    from rewag_ros.base.errors import RewagError

    path = Path(path)
    ts = typestore()
    reader = _open(path)
    try:
        roles = (topics or BagTopics()).resolve({c.topic: c.msgtype for c in reader.connections},
                                                path)
        conns = [c for c in reader.connections
                 if c.topic in (roles['image'], roles['camera_info'])]
        cam = None
        for conn, _, raw in reader.messages(connections=conns):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == roles['camera_info']:
                cam = _camera_info(msg)
                continue
            t = _stamp(msg.header)
            try:
                image = _image_rgb(msg)
            except RewagError as exc:
                if rejected is None:
                    raise BagError(f'{path}: frame at t={t:.3f} s: {exc}') from exc
                rejected.append((t, str(exc)))
                continue
            yield t, image, (cam if info else (None if cam is None else cam.K))
    finally:
        reader.close()


def read_drive(path: str | Path, load_images: bool = True,
               topics: BagTopics | None = None) -> DriveBag:
    """Read every drive topic of the bag at ``path`` into a `DriveBag` (topics: `BagTopics`)."""
    path = Path(path)
    ts = typestore()
    reader = _open(path)
    try:
        stored = {c.topic: c.msgtype for c in reader.connections}
        roles = (topics or BagTopics()).resolve(stored, f'bag {path}')
        role_of = {t: r for r, t in roles.items()}
        acc: dict[str, list] = {r: [] for r in ROLE_TYPES}
        frame_ids: dict[str, str] = {}
        static_tf: dict[str, tuple] = {}
        cam: CameraInfo | None = None
        frames: list[np.ndarray] = []
        conns = [c for c in reader.connections if c.topic in role_of]
        for conn, t_ns, raw in reader.messages(connections=conns):
            role = role_of[conn.topic]
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            if hasattr(msg, 'header'):
                frame_ids.setdefault(conn.topic, msg.header.frame_id)
            if role == 'image':
                acc[role].append(_stamp(msg.header))
                if load_images:
                    frames.append(_image_rgb(msg))
            elif role == 'camera_info':
                acc[role].append(_stamp(msg.header))
                if cam is None:
                    cam = _camera_info(msg)
            elif role == 'odom':
                frame_ids.setdefault('/odom child', msg.child_frame_id)
                p = msg.pose.pose
                cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
                idx = np.array([0, 1, 5])
                tw = msg.twist.twist
                acc[role].append((_stamp(msg.header), p.position.x, p.position.y,
                                  _yaw(p.orientation), cov[idx[:, None], idx[None, :]],
                                  (tw.linear.x, tw.linear.y, tw.angular.z)))
            elif role == 'imu':
                q = msg.orientation
                acc[role].append((_stamp(msg.header), _yaw(q),
                                  float(msg.orientation_covariance[8]), (q.x, q.y, q.z, q.w)))
            elif role == 'compass':
                # Float64 has no header: its stamp is the bag record time (= header time).
                sec, nsec = divmod(int(t_ns), 1_000_000_000)
                acc[role].append((sec + 1e-9 * nsec, float(msg.data)))
            elif role == 'magnetometer':
                m = msg.magnetic_field
                acc[role].append((_stamp(msg.header), m.x, m.y, m.z))
            elif role == 'gt_pose':
                p = msg.pose
                acc[role].append((_stamp(msg.header), p.position.x, p.position.y,
                                  _yaw(p.orientation)))
            elif role == 'fix':
                known = msg.position_covariance_type > 0
                var = np.asarray(msg.position_covariance, float)[[0, 4, 8]]
                acc[role].append((_stamp(msg.header), msg.latitude, msg.longitude,
                                  msg.altitude, *(var if known else np.full(3, np.nan))))
            elif role == 'tf_static':
                for tf in msg.transforms:
                    tr = tf.transform.translation
                    static_tf[tf.child_frame_id] = (tf.header.frame_id, (tr.x, tr.y, tr.z),
                                                    _yaw(tf.transform.rotation))
        config = _config(path)
    finally:
        reader.close()
    if cam is None:
        raise BagError(f'bag {path} has no {roles["camera_info"]} message')
    odom = acc['odom']
    imu = acc['imu']
    compass = np.asarray(acc['compass'], dtype=float).reshape(-1, 2)
    mag = np.asarray(acc['magnetometer'], dtype=float).reshape(-1, 4)
    gt = np.asarray(acc['gt_pose'], dtype=float).reshape(-1, 4)
    fix = np.asarray(acc['fix'], dtype=float).reshape(-1, 7)
    size = cam.size
    return DriveBag(
        path=path, topics=stored,
        frame_t=np.asarray(acc['image'], dtype=float),
        frames=np.stack(frames) if load_images and frames else (
            np.zeros((0, size[1], size[0], 3), np.uint8) if load_images else None),
        K=cam.K, image_size=size,
        odom_t=np.asarray([o[0] for o in odom], dtype=float),
        odom_pose=np.asarray([o[1:4] for o in odom], dtype=float).reshape(-1, 3),
        odom_pose_cov=np.asarray([o[4] for o in odom], dtype=float).reshape(-1, 3, 3),
        odom_twist=np.asarray([o[5] for o in odom], dtype=float).reshape(-1, 3),
        imu_t=np.asarray([m[0] for m in imu], dtype=float),
        imu_yaw=np.asarray([m[1] for m in imu], dtype=float),
        imu_yaw_var=np.asarray([m[2] for m in imu], dtype=float),
        imu_quat=np.asarray([m[3] for m in imu], dtype=float).reshape(-1, 4),
        compass_t=compass[:, 0], compass_bearing_deg=compass[:, 1],
        gt_t=gt[:, 0], gt_pose=gt[:, 1:],
        fix_t=fix[:, 0], fix_llh=fix[:, 1:4], fix_var=fix[:, 4:],
        mag_t=mag[:, 0], mag_field=mag[:, 1:],
        D=cam.D, distortion_model=cam.distortion_model, static_tf=static_tf, roles=roles,
        frame_ids=frame_ids, config=config)
