"""
What the geolocalizer hands a navigation stack: map -> odom on ``/tf`` and AMCL's particle cloud.

Both use the upstream message types, so tf2 listeners, RViz and Nav2 take them as they take
AMCL's: ``tf2_msgs/msg/TFMessage`` on ``/tf`` (REP-105 map -> odom, post-dated by
``transform_tolerance`` as AMCL does) and ``nav2_msgs/msg/ParticleCloud`` with the particle
weights. Where ``tf2_ros`` is importable (a ROS install) its `TransformBroadcaster` sends the
transform; elsewhere an rclpy publisher with tf2's QoS does, using the ``tf2_msgs`` package that
``make setup`` builds into the venv (``interfaces/``). When a package is missing the output falls
back (no ``/tf``; ``PoseArray`` particles) and `MISSING_HINT` says how to get it.
"""

from __future__ import annotations

import importlib
from typing import Literal

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseArray
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from rewag_ros.base.errors import ConfigError, ShapeError
from rewag_ros.nodes import conversions as cv

# tf2_ros' DynamicBroadcasterQoS: what tf2 listeners subscribe /tf with.
TF_QOS = QoSProfile(depth=100, history=HistoryPolicy.KEEP_LAST,
                    reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
CLOUD_TYPES = ('nav2', 'pose_array')
MISSING_HINT = ('`make setup` builds tf2_msgs and nav2_msgs from interfaces/ into the venv; on a '
                'ROS install, install ros-jazzy-tf2-ros and ros-jazzy-nav2-msgs')


def _optional(module: str, name: str):
    """``module.name`` where the module is importable, else None."""
    try:
        return getattr(importlib.import_module(module), name)
    except ImportError:
        return None


def post_dated(stamp: Time, seconds: float) -> Time:
    """``stamp`` + ``seconds``: post-dated as AMCL does with its transform_tolerance."""
    ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec) + round(float(seconds) * 1e9)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


class MapOdomBroadcaster:
    """Sends map -> odom on ``/tf``; build it with `map_odom_broadcaster`."""

    def __init__(self, node, tolerance_s: float, frame_id: str, child_frame_id: str,
                 broadcaster_cls=None, message_cls=None):
        self.tolerance_s = float(tolerance_s)
        self.frame_id, self.child_frame_id = frame_id, child_frame_id
        if broadcaster_cls is not None:
            self.backend = 'tf2_ros'
            self._broadcaster = broadcaster_cls(node)    # with tf2's own QoS (= TF_QOS)
            self.publisher = self._broadcaster.pub_tf
            self._send = self._broadcaster.sendTransform
        else:
            self.backend = 'tf2_msgs'
            self._message_cls = message_cls
            self.publisher = node.create_publisher(message_cls, '/tf', TF_QOS)
            self._send = lambda tf: self.publisher.publish(self._message_cls(transforms=[tf]))

    def send(self, mean_xy, yaw: float, odom_pose, stamp: Time) -> None:
        """
        Broadcast map -> odom = (map -> base_link) * (odom -> base_link)^-1.

        ``mean_xy (2,)`` and ``yaw`` are the estimate of base_link in the map frame,
        ``odom_pose = (x, y, yaw)`` the odometry it was computed with, ``stamp`` the update's
        time; the transform is stamped ``stamp + tolerance_s``.
        """
        self._send(cv.map_to_odom_msg(mean_xy, float(yaw), odom_pose,
                                      post_dated(stamp, self.tolerance_s), self.frame_id,
                                      self.child_frame_id))


def map_odom_broadcaster(node, tolerance_s: float, frame_id: str = 'map',
                         child_frame_id: str = 'odom') -> tuple[MapOdomBroadcaster | None, str]:
    """Return ``(broadcaster, '')``, or ``(None, why)`` where neither tf2_ros nor tf2_msgs is."""
    broadcaster_cls = _optional('tf2_ros', 'TransformBroadcaster')
    message_cls = None if broadcaster_cls else _optional('tf2_msgs.msg', 'TFMessage')
    if broadcaster_cls is None and message_cls is None:
        return None, 'tf2_msgs is not importable: map -> odom is not broadcast on /tf'
    return MapOdomBroadcaster(node, tolerance_s, frame_id, child_frame_id, broadcaster_cls,
                              message_cls), ''


def particle_cloud_class(kind: Literal['nav2', 'pose_array']) -> tuple[type, str]:
    """
    Message class of ``~/particles`` for ``particle_cloud_type`` ``kind``, and a problem or ''.

    'nav2' is ``nav2_msgs/msg/ParticleCloud``; without nav2_msgs it falls back to ``PoseArray``
    and says so.
    """
    if kind not in CLOUD_TYPES:
        raise ConfigError(f'particle_cloud_type {kind!r} is unknown; valid: {list(CLOUD_TYPES)}')
    if kind == 'pose_array':
        return PoseArray, ''
    cloud = _optional('nav2_msgs.msg', 'ParticleCloud')
    if cloud is None:
        return PoseArray, 'nav2_msgs is not importable: ~/particles is a geometry_msgs/PoseArray'
    return cloud, ''


def particle_weights(log_weights: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Weights of the particles ``idx`` of ``log_weights (N,)``, normalised to sum to 1."""
    lw = np.asarray(log_weights, dtype=float)[idx]
    if lw.size == 0:
        return lw
    w = np.exp(lw - lw.max()) if np.isfinite(lw.max()) else np.zeros_like(lw)
    total = w.sum()
    if not np.isfinite(total) or total <= 0:   # every weight NaN/-inf: say "no preference"
        return np.full(lw.shape, 1.0 / lw.size)
    return w / total


def particle_cloud_msg(cls: type, particles: np.ndarray, yaws, log_weights: np.ndarray,
                       stamp: Time, max_out: int, frame_id: str = 'map'):
    """
    Build ``~/particles`` as ``cls`` (PoseArray or ParticleCloud) from at most ``max_out``.

    ``particles (N, 2)`` map xy, ``yaws`` scalar or ``(N,)``, ``log_weights (N,)``. The
    particles are decimated evenly (`conversions.decimate`); a ParticleCloud carries their
    weights renormalised over the published ones, so they sum to 1 as AMCL's do.
    """
    poses = cv.particles_msg(particles, yaws, stamp, max_out, frame_id)
    if cls is PoseArray:
        return poses
    if np.shape(log_weights) != (len(particles),):
        raise ShapeError(f'log_weights must be ({len(particles)},), got {np.shape(log_weights)}')
    weights = particle_weights(log_weights, cv.decimate(len(particles), max_out))
    particle_cls = _optional('nav2_msgs.msg', 'Particle')
    msg = cls()
    msg.header = poses.header
    msg.particles = [particle_cls(pose=p, weight=float(w)) for p, w in zip(poses.poses, weights)]
    return msg
