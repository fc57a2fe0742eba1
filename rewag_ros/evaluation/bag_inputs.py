"""
What `rewag eval` reads from a bag: frames in the network's view, heading, ground truth.

`BagInputs` opens a bag with the topic roles of `rewag_ros.io.bag_reader.BagTopics` (raw-style
or robot-style names found automatically, or named explicitly) and gives the replay:

* ``frames()``: ``(t, image (H, W, 3) uint8 RGB, K (3, 3))`` per decodable frame. A camera with
  distortion (CameraInfo ``D``, OpenCV's convention: pixel centres at integer coordinates) is
  resampled into the network's canonical pinhole crop by `rewag_ros.io.camera_model.CameraModel`,
  with the crop's principal point expressed in that convention (`opencv_intrinsics`), so ``K``
  is then the crop's (a camera narrower than the crop: only undistorted, at its own ``K``,
  `CameraModel.for_crop`); an undistorted camera's frames are passed on untouched with their
  own ``K``.
  Frames that do not decode (corrupt JPEG/PNG) are skipped and listed in ``rejected_frames`` as
  ``(t, reason)``.
* ``heading_t (M,)``, ``heading_yaw (M,)``: true ENU yaw from the compass (``Float64``
  bearing), the IMU orientation or the magnetometer (``MagneticField``, tilt-compensated with
  the latest IMU orientation when the bag has one); ``declination_rad`` turns magnetic into
  true headings. Magnetometer samples that give no heading are skipped and counted.
* ``truth_at(t) -> (K, 2)`` and ``truth_xy (M, 2)``: ground truth in the map frame from a
  ``PoseStamped`` topic, or from a ``NavSatFix`` topic converted to the tile DB's map frame
  through its geodetic origin (`rewag_ros.base.geodesy.LocalTangentPlane`); fixes without a
  fix status or with non-finite coordinates are skipped. ``truth_source`` names it.

Camera mounting yaw: ``camera_yaw_rad`` if given, else the yaw of the image's frame in
base_link on ``/tf_static``, else 0. As in the node, the filter then tracks the camera: the yaw
is added to the odometry (``odom_pose (M, 3)``) and to the heading (``heading_yaw``).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from rewag_ros.base.errors import BagError, ConfigError, RewagError
from rewag_ros.base.frames import bearing_deg_to_yaw
from rewag_ros.io.bag_reader import BagTopics, iter_frames, read_drive, stored_topics

POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
FIX_TYPE = 'sensor_msgs/msg/NavSatFix'


def _topics_for_truth(topics: BagTopics, gt_topic: str, path: Path) -> tuple[BagTopics, str]:
    """Put ``gt_topic`` into the role its message type fills; return the topics and role."""
    if not gt_topic:
        return topics, ''
    stored = stored_topics(path)
    topic = gt_topic if gt_topic.startswith('/') else '/' + gt_topic
    kind = stored.get(topic)
    if kind == FIX_TYPE:
        return replace(topics, fix=topic), 'fix'
    if kind == POSE_TYPE:
        return replace(topics, gt_pose=topic), 'gt_pose'
    if kind is None:
        raise BagError(f'{path}: no ground-truth topic {topic}; the bag has {sorted(stored)}')
    raise BagError(f'{path}: ground-truth topic {topic} is {kind}; it must be {POSE_TYPE} or '
                   f'{FIX_TYPE}')


class BagInputs:
    """One bag's frames, heading and ground truth for the replay (module docstring)."""

    def __init__(self, path: str | Path, cfg, geo_origin: tuple[float, float] | None,
                 model_cfg):
        """Read the bag's non-image topics; ``cfg`` is an `EvalConfig`."""
        self.path = Path(path)
        self.cfg = cfg
        self.model_cfg = model_cfg
        topics, truth_role = _topics_for_truth(cfg.topics, cfg.gt_topic, self.path)
        self.topics = topics
        self.bag = read_drive(self.path, load_images=False, topics=topics)
        self.rejected_frames: list[tuple[float, str]] = []
        self.rejected_headings = 0
        self.heading_t, self.heading_yaw = self._heading()
        self._truth(truth_role, geo_origin)
        yaw = cfg.camera_yaw_rad
        self.camera_yaw = float(yaw if yaw is not None else (self.bag.camera_yaw() or 0.0))
        self.odom_pose = self.bag.odom_pose + np.array([0.0, 0.0, self.camera_yaw])
        self.heading_yaw = self.heading_yaw + self.camera_yaw
        self._camera = None

    # ---- heading ---------------------------------------------------------------------------
    def _heading(self) -> tuple[np.ndarray, np.ndarray]:
        bag, source = self.bag, self.cfg.heading_source
        have = [n for n, t in (('compass', bag.compass_t), ('imu', bag.imu_t),
                               ('magnetometer', bag.mag_t)) if len(t)]
        if source not in have:
            raise BagError(f'{self.path}: no {source} messages for heading_source={source} (the '
                           f'bag has {", ".join(have) or "no heading topic"}: choose one with '
                           '--heading-source, or name the topic with --heading-topic)')
        if source == 'compass':
            return bag.compass_t, bearing_deg_to_yaw(bag.compass_bearing_deg,
                                                     self.cfg.declination_rad)
        if source == 'imu':
            return bag.imu_t, bag.imu_yaw
        from rewag_ros.io.magnetometer import heading_from_field
        t_out, yaw_out = [], []
        for t, m in zip(bag.mag_t, bag.mag_field):
            k = int(np.searchsorted(bag.imu_t, t, side='right')) - 1
            q = bag.imu_quat[k] if k >= 0 else None
            try:
                yaw_out.append(heading_from_field(m, self.cfg.declination_rad, q))
                t_out.append(t)
            except RewagError:
                self.rejected_headings += 1
        return np.asarray(t_out, float), np.asarray(yaw_out, float)

    # ---- ground truth ----------------------------------------------------------------------
    def _truth(self, role: str, geo_origin) -> None:
        bag = self.bag
        if not role:
            role = 'gt_pose' if len(bag.gt_t) else ('fix' if len(bag.fix_t) else '')
        if role == 'gt_pose' and len(bag.gt_t):
            self.truth_t, self.truth_xy = bag.gt_t, bag.gt_pose[:, :2]
            self.truth_source = {'topic': bag.roles['gt_pose'], 'type': POSE_TYPE,
                                 'frame': 'map'}
            return
        if role == 'fix' and len(bag.fix_t):
            if geo_origin is None:
                raise ConfigError(f'{self.path}: scoring against {bag.roles["fix"]} needs a '
                                  'georeferenced tile DB (its db.yaml has no geo_origin)')
            from rewag_ros.base.geodesy import LocalTangentPlane
            ok = np.all(np.isfinite(bag.fix_llh[:, :2]), axis=1)
            if not ok.any():
                raise BagError(f'{self.path}: no finite fix on {bag.roles["fix"]}')
            e, n, _ = LocalTangentPlane(*geo_origin).to_enu(bag.fix_llh[ok, 0],
                                                            bag.fix_llh[ok, 1], 0.0)
            self.truth_t, self.truth_xy = bag.fix_t[ok], np.column_stack([e, n])
            self.truth_source = {'topic': bag.roles['fix'], 'type': FIX_TYPE,
                                 'frame': f'ENU at the DB origin {list(geo_origin)}',
                                 'fixes': int(ok.sum()), 'skipped': int((~ok).sum())}
            return
        raise BagError(f'{self.path}: no ground truth: the bag has neither a pose topic '
                       '(/ground_truth/pose) nor a NavSatFix topic (/gps/fix, '
                       '/ground_truth/fix); name one with --gt-topic')

    def truth_at(self, t) -> np.ndarray:
        """Ground-truth (x, y) ``(K, 2)`` at stamps ``t (K,)``, linearly interpolated."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        return np.column_stack([np.interp(t, self.truth_t, self.truth_xy[:, 0]),
                                np.interp(t, self.truth_t, self.truth_xy[:, 1])])

    # ---- frames ---------------------------------------------------------------------------
    def _to_crop(self, image: np.ndarray, cam) -> tuple[np.ndarray, np.ndarray]:
        """Distorted frame -> (canonical crop ``(h, w, 3)``, its K), or its `pinhole` view."""
        from rewag_ros.io.camera_model import CameraModel, opencv_intrinsics
        from rewag_ros.model.preprocess import canonical_intrinsics

        key = (cam.K.tobytes(), cam.D.tobytes(), cam.distortion_model, tuple(cam.size))
        if self._camera is None or self._camera[0] != key:
            self._camera = (key, CameraModel(cam.K, cam.D, cam.distortion_model, cam.size))
        K_out = canonical_intrinsics(self.model_cfg)
        size_out = (self.model_cfg.ground_w, self.model_cfg.ground_h)
        view, K = self._camera[1].for_crop(image, opencv_intrinsics(K_out), size_out)
        return view, K_out if K is None else K

    def frames(self):
        """Yield ``(t, image (H, W, 3) uint8, K (3, 3))`` per decodable frame (module doc)."""
        for t, image, cam in iter_frames(self.path, self.topics, info=True,
                                         rejected=self.rejected_frames):
            cam = cam if cam is not None else self.bag.camera
            if not np.any(cam.D):
                yield t, image, cam.K
                continue
            try:
                crop, K = self._to_crop(image, cam)
            except RewagError as exc:
                self.rejected_frames.append((t, str(exc)))
                continue
            yield t, crop, K

    def summary(self) -> dict:
        """Return what was read, for metrics.json: topics, truth source, camera, rejections."""
        first = self.rejected_frames[0][1] if self.rejected_frames else None
        return {'topics': dict(self.bag.roles), 'ground_truth': self.truth_source,
                'heading_source': self.cfg.heading_source,
                'camera': {'distortion_model': self.bag.distortion_model,
                           'D': [float(v) for v in self.bag.D],
                           'image_size': list(self.bag.image_size),
                           'yaw_rad': self.camera_yaw},
                'rejected_frames': len(self.rejected_frames), 'first_rejection': first,
                'rejected_headings': self.rejected_headings}


__all__ = ['BagInputs']
