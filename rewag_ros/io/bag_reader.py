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
    bag.frame_ids      {topic: header.frame_id}, plus '/odom child' -> child_frame_id
    bag.topics         {topic: msgtype} as stored in the bag
    bag.config         the resolved drive + world config (sidecar rewag_drive.yaml, else the
                       bag's custom_data 'rewag_drive'), {} if neither exists
    bag.t0             first message time (s); all stamps are absolute header times in seconds

    bag.gt_at(t) -> (K, 3)  ground truth interpolated at times t (yaw interpolated unwrapped)
    for t, image, K in iter_frames('drive_bag'): ...   # streams frames without holding them all

Missing required topics raise `BagError` naming them. Images in rgb8, bgr8 or mono8 are returned
as RGB.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from rosbags.rosbag2 import Reader

from rewag_ros.base.errors import BagError
from rewag_ros.base.frames import quaternion_to_yaw, wrap_angle
from rewag_ros.io.bag_writer import TOPICS, typestore

SIDECAR_NAME = 'rewag_drive.yaml'
REQUIRED_TOPICS = ('/camera/image_raw', '/camera/camera_info', '/odom', '/compass/bearing_deg',
                   '/ground_truth/pose')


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

    @property
    def t0(self) -> float:
        """Earliest stamp of any topic (s)."""
        stamps = [a[0] for a in (self.frame_t, self.odom_t, self.gt_t) if len(a)]
        return float(min(stamps)) if stamps else 0.0

    def gt_at(self, t) -> np.ndarray:
        """Ground truth (x, y, yaw) ``(K, 3)`` interpolated at stamps ``t (K,)`` (seconds)."""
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


def iter_frames(path: str | Path) -> Iterator[tuple[float, np.ndarray, np.ndarray | None]]:
    """Yield ``(t, image (H, W, 3) uint8 RGB, K (3, 3) or None)`` in time order."""
    path = Path(path)
    ts = typestore()
    reader = _open(path)
    try:
        conns = [c for c in reader.connections
                 if c.topic in ('/camera/image_raw', '/camera/camera_info')]
        K = None
        for conn, _, raw in reader.messages(connections=conns):
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == '/camera/camera_info':
                K = np.asarray(msg.k, dtype=float).reshape(3, 3)
            else:
                yield _stamp(msg.header), _image_rgb(msg), K
    finally:
        reader.close()


def read_drive(path: str | Path, load_images: bool = True) -> DriveBag:
    """Read every drive topic of the bag at ``path`` into a `DriveBag`."""
    path = Path(path)
    ts = typestore()
    reader = _open(path)
    try:
        topics = {c.topic: c.msgtype for c in reader.connections}
        missing = [t for t in REQUIRED_TOPICS if t not in topics]
        if missing:
            raise BagError(f'bag {path} lacks topic(s) {missing}; it has {sorted(topics)}')
        wrong = [t for t in topics if t in TOPICS and topics[t] != TOPICS[t]]
        if wrong:
            raise BagError(f'bag {path}: unexpected message types for {wrong}')
        acc: dict[str, list] = {t: [] for t in TOPICS}
        frame_ids: dict[str, str] = {}
        K, size = None, (0, 0)
        frames: list[np.ndarray] = []
        conns = [c for c in reader.connections if c.topic in TOPICS]
        for conn, t_ns, raw in reader.messages(connections=conns):
            topic = conn.topic
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            if hasattr(msg, 'header'):
                frame_ids.setdefault(topic, msg.header.frame_id)
            if topic == '/camera/image_raw':
                acc[topic].append(_stamp(msg.header))
                if load_images:
                    frames.append(_image_rgb(msg))
            elif topic == '/camera/camera_info':
                acc[topic].append(_stamp(msg.header))
                if K is None:
                    K = np.asarray(msg.k, dtype=float).reshape(3, 3)
                    size = (int(msg.width), int(msg.height))
            elif topic == '/odom':
                frame_ids.setdefault('/odom child', msg.child_frame_id)
                p = msg.pose.pose
                cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
                idx = np.array([0, 1, 5])
                tw = msg.twist.twist
                acc[topic].append((_stamp(msg.header), p.position.x, p.position.y,
                                   _yaw(p.orientation), cov[idx[:, None], idx[None, :]],
                                   (tw.linear.x, tw.linear.y, tw.angular.z)))
            elif topic == '/imu/data':
                acc[topic].append((_stamp(msg.header), _yaw(msg.orientation),
                                   float(msg.orientation_covariance[8])))
            elif topic == '/compass/bearing_deg':
                # Float64 has no header: its stamp is the bag record time (= header time).
                sec, nsec = divmod(int(t_ns), 1_000_000_000)
                acc[topic].append((sec + 1e-9 * nsec, float(msg.data)))
            elif topic == '/ground_truth/pose':
                p = msg.pose
                acc[topic].append((_stamp(msg.header), p.position.x, p.position.y,
                                   _yaw(p.orientation)))
            elif topic == '/ground_truth/fix':
                acc[topic].append((_stamp(msg.header), msg.latitude, msg.longitude,
                                   msg.altitude))
        config = _config(path)
    finally:
        reader.close()
    if K is None:
        raise BagError(f'bag {path} has no /camera/camera_info message')
    odom = acc['/odom']
    imu = acc['/imu/data']
    compass = np.asarray(acc['/compass/bearing_deg'], dtype=float).reshape(-1, 2)
    gt = np.asarray(acc['/ground_truth/pose'], dtype=float).reshape(-1, 4)
    fix = np.asarray(acc['/ground_truth/fix'], dtype=float).reshape(-1, 4)
    return DriveBag(
        path=path, topics=topics,
        frame_t=np.asarray(acc['/camera/image_raw'], dtype=float),
        frames=np.stack(frames) if load_images and frames else (
            np.zeros((0, size[1], size[0], 3), np.uint8) if load_images else None),
        K=K, image_size=size,
        odom_t=np.asarray([o[0] for o in odom], dtype=float),
        odom_pose=np.asarray([o[1:4] for o in odom], dtype=float).reshape(-1, 3),
        odom_pose_cov=np.asarray([o[4] for o in odom], dtype=float).reshape(-1, 3, 3),
        odom_twist=np.asarray([o[5] for o in odom], dtype=float).reshape(-1, 3),
        imu_t=np.asarray([m[0] for m in imu], dtype=float),
        imu_yaw=np.asarray([m[1] for m in imu], dtype=float),
        imu_yaw_var=np.asarray([m[2] for m in imu], dtype=float),
        compass_t=compass[:, 0], compass_bearing_deg=compass[:, 1],
        gt_t=gt[:, 0], gt_pose=gt[:, 1:],
        fix_t=fix[:, 0], fix_llh=fix[:, 1:],
        frame_ids=frame_ids, config=config)
