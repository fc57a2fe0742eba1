"""
Kidnap bags: drive A up to a switch, then drive B, as one rosbag2 (ROS-free, `rosbags`).

API::

    from rewag_ros.io.bag_splice import splice_kidnap
    info = splice_kidnap('driveA', 'driveB', 'kidnap_bag', switch_s=80.0)   # or switch_frames=60
    info.switch_t      first B stamp in the output (s, absolute; ``switch_ns`` exactly); A's part
                       ends one odometry step before it
    info.offset_ns     added to every B stamp (bag receive time and header stamps)
    info.odom_transform (x, y, yaw) applied to every B odometry pose
    info.counts        {topic: (messages from A, messages from B)}

The output holds A's messages whose receive time is at most ``t0(A) + switch_s`` (or up to and
including the stamp of A's ``switch_frames``-th image), followed by all of B's with their stamps
shifted so B's first message comes one sample period (A's median odometry step) after A's last.
Nothing in the odometry reports the jump: B's odometry poses are re-expressed by the rigid
transform ``T = odomA_last * inverse(odomB_first)`` (a yaw about z and a translation), so the odom
frame continues from A's last pose; the pose covariance is rotated with it and the twist, which
nav_msgs/Odometry gives in ``child_frame_id`` (the robot body), is unchanged by a change of odom
frame. Ground truth, fix, IMU, compass, images and camera info are copied (B's with shifted
stamps), so the ground truth jumps to the new place. The message header stamps of B (including
the headers inside a tf2_msgs/TFMessage) are shifted by the same offset as the receive times.

The output's sidecar ``rewag_drive.yaml`` (also its ``custom_data``) is A's drive config with a
``kidnap:`` section (both bags, switch time, offset, transform). The bag is written into a
staging directory and renamed into place; on bad input (`SpliceError`: topic sets or types that
differ, a switch outside A, a missing odometry topic, an existing output) nothing is written.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import yaml
from rosbags.rosbag2 import Reader, Writer

from rewag_ros.base.errors import BagError
from rewag_ros.base.frames import quaternion_to_yaw, rotation_2d, wrap_angle
from rewag_ros.io.bag_reader import SIDECAR_NAME, BagTopics, _config, _open
from rewag_ros.io.bag_writer import BAG_VERSION, STORAGES, typestore

ODOM_TYPE = 'nav_msgs/msg/Odometry'


class SpliceError(BagError):
    """Two bags cannot be spliced (different topics, a switch outside drive A, ...)."""


@dataclass(frozen=True)
class SpliceInfo:
    """What `splice_kidnap` wrote (see the module docstring)."""

    path: Path
    switch_t: float
    last_a_t: float
    offset_ns: int
    odom_transform: tuple[float, float, float]
    counts: dict
    switch_ns: int = 0

    def to_dict(self) -> dict:
        """Plain-YAML form (the sidecar's ``kidnap:`` section, without the bag names)."""
        return {'switch_t': self.switch_t, 'switch_ns': int(self.switch_ns),
                'last_a_t': self.last_a_t,
                'offset_ns': int(self.offset_ns),
                'odom_transform': [float(v) for v in self.odom_transform],
                'counts': {t: list(map(int, c)) for t, c in self.counts.items()}}


def _topics(reader: Reader) -> dict[str, str]:
    return {c.topic: c.msgtype for c in reader.connections}


def _storage(path: Path) -> str:
    return 'mcap' if any(path.glob('*.mcap')) else 'sqlite3'


def _shift_headers(msg, offset_ns: int) -> None:
    """Add ``offset_ns`` to every std_msgs/Header stamp inside ``msg`` (in place)."""
    if getattr(msg, '__msgtype__', '') == 'std_msgs/msg/Header':
        total = msg.stamp.sec * 1_000_000_000 + msg.stamp.nanosec + int(offset_ns)
        if total < 0:
            raise SpliceError('shifting drive B would give a negative stamp')
        msg.stamp.sec, msg.stamp.nanosec = divmod(total, 1_000_000_000)
        return
    if not dataclasses.is_dataclass(msg):
        return
    for f in dataclasses.fields(msg):
        value = getattr(msg, f.name)
        if isinstance(value, list):
            for item in value:
                _shift_headers(item, offset_ns)
        elif dataclasses.is_dataclass(value):
            _shift_headers(value, offset_ns)


def _odom_xyyaw(msg) -> tuple[float, float, float]:
    p, q = msg.pose.pose.position, msg.pose.pose.orientation
    return float(p.x), float(p.y), float(quaternion_to_yaw(q.x, q.y, q.z, q.w))


def compose_transform(a_last, b_first) -> tuple[float, float, float]:
    """``T = a_last * inverse(b_first)`` for SE(2) poses (x, y, yaw): maps B's odom into A's."""
    ax, ay, ayaw = map(float, a_last)
    bx, by, byaw = map(float, b_first)
    dyaw = float(wrap_angle(ayaw - byaw))
    t = np.array([ax, ay]) - rotation_2d(dyaw) @ np.array([bx, by])
    return float(t[0]), float(t[1]), dyaw


def _transform_odom(msg, transform) -> None:
    """Re-express an Odometry pose (and its covariance) by ``transform`` (x, y, yaw), in place."""
    tx, ty, dyaw = transform
    R = rotation_2d(dyaw)
    p = msg.pose.pose.position
    p.x, p.y = (R @ np.array([p.x, p.y]) + np.array([tx, ty])).tolist()
    q = msg.pose.pose.orientation
    c, s = np.cos(0.5 * dyaw), np.sin(0.5 * dyaw)       # q' = q_z(dyaw) * q
    q.x, q.y, q.z, q.w = (c * q.x - s * q.y, c * q.y + s * q.x,
                          c * q.z + s * q.w, c * q.w - s * q.z)
    R3 = np.eye(3)
    R3[:2, :2] = R
    J = np.kron(np.eye(2), R3)                          # position and rotation-vector blocks
    cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
    msg.pose.covariance = (J @ cov @ J.T).reshape(-1)


def _cut_ns(reader: Reader, path: Path, switch_s: float | None,
            switch_frames: int | None) -> int:
    """Receive time (ns) of A's last kept message."""
    if (switch_s is None) == (switch_frames is None):
        raise SpliceError('give exactly one of switch_s and switch_frames')
    if switch_s is not None:
        if not 0 < switch_s <= reader.duration * 1e-9:
            raise SpliceError(f'switch_s={switch_s} is outside drive A ({path}: '
                              f'{reader.duration * 1e-9:.3f} s long)')
        return int(reader.start_time + round(switch_s * 1e9))
    image = BagTopics().resolve(_topics(reader), path)['image']
    conns = [c for c in reader.connections if c.topic == image]
    n = sum(c.msgcount for c in conns)
    if not 0 < switch_frames <= n:
        raise SpliceError(f'switch_frames={switch_frames} is outside drive A ({path} has {n} '
                          f'images on {image})')
    for k, (_, t_ns, _) in enumerate(reader.messages(connections=conns), 1):
        if k == switch_frames:
            return int(t_ns)
    raise SpliceError(f'{path}: fewer than {switch_frames} images')  # pragma: no cover


def _first_last_odom(reader: Reader, topic: str, cut_ns: int | None):
    """``(first odom message, last one at or before cut_ns)`` of ``topic`` (None: none)."""
    ts = typestore()
    conns = [c for c in reader.connections if c.topic == topic]
    first = last = None
    for conn, t_ns, raw in reader.messages(connections=conns):
        if cut_ns is not None and t_ns > cut_ns:
            break
        msg = ts.deserialize_cdr(raw, conn.msgtype)
        first = msg if first is None else first
        last = msg
        if cut_ns is None:
            break
    return first, last


def _odom_step_ns(reader: Reader, topic: str) -> int:
    conns = [c for c in reader.connections if c.topic == topic]
    t = np.array([t_ns for _, t_ns, _ in reader.messages(connections=conns)], dtype=np.int64)
    return int(np.median(np.diff(t))) if len(t) > 1 else 1


def splice_kidnap(bag_a: str | Path, bag_b: str | Path, out: str | Path,
                  switch_s: float | None = None, switch_frames: int | None = None,
                  odom_topic: str = '') -> SpliceInfo:
    """Write drive A up to the switch, then drive B, to the new bag directory ``out``."""
    bag_a, bag_b, out = Path(bag_a), Path(bag_b), Path(out)
    if out.exists():
        raise SpliceError(f'{out} exists already; choose a new output or remove it')
    ra, rb = _open(bag_a), _open(bag_b)
    try:
        ta, tb = _topics(ra), _topics(rb)
        if ta != tb:
            diff = sorted(set(ta.items()) ^ set(tb.items()))
            raise SpliceError(f'{bag_a} and {bag_b} have different topics or types: {diff}')
        odom = BagTopics(odom=odom_topic).resolve(ta, bag_a)['odom']
        cut = _cut_ns(ra, bag_a, switch_s, switch_frames)
        _, a_last = _first_last_odom(ra, odom, cut)
        b_first, _ = _first_last_odom(rb, odom, None)
        if a_last is None or b_first is None:
            raise SpliceError(f'no {odom} message in {bag_a if a_last is None else bag_b}'
                              f'{" before the switch" if a_last is None else ""}')
        transform = compose_transform(_odom_xyyaw(a_last), _odom_xyyaw(b_first))
        step = _odom_step_ns(ra, odom)
        stage = out.parent / f'.{out.name}.partial'
        if stage.exists():
            shutil.rmtree(stage)
        stage.mkdir(parents=True)
        try:
            counts, last_a, offset = _write(ra, rb, stage / out.name, cut, step, transform,
                                            odom, _storage(bag_a), _sidecar(bag_a, bag_b))
            info = SpliceInfo(out, (rb.start_time + offset) * 1e-9, last_a * 1e-9, int(offset),
                              transform, counts, int(rb.start_time + offset))
            _finish_sidecar(stage / out.name, bag_a, bag_b, info)
            os.rename(stage / out.name, out)
        finally:
            shutil.rmtree(stage, ignore_errors=True)
    finally:
        ra.close()
        rb.close()
    return info


def _sidecar(bag_a: Path, bag_b: Path) -> dict:
    cfg = dict(_config(bag_a))
    cfg['kidnap'] = {'bag_a': str(bag_a.resolve()), 'bag_b': str(bag_b.resolve())}
    return cfg


def _finish_sidecar(path: Path, bag_a: Path, bag_b: Path, info: SpliceInfo) -> None:
    cfg = _sidecar(bag_a, bag_b)
    cfg['kidnap'].update(info.to_dict())
    (path / SIDECAR_NAME).write_text(yaml.safe_dump(cfg, sort_keys=False))


def _write(ra: Reader, rb: Reader, path: Path, cut: int, step: int, transform, odom: str,
           storage: str, sidecar: dict) -> tuple[dict, int, int]:
    """
    Copy A up to ``cut``, then B shifted to start ``step`` ns after A's last message.

    Return ``(counts, A's last receive time, B's offset)`` (ns): the offset follows from the copy
    of A, so A is read once.
    """
    ts = typestore()
    writer = Writer(path, version=BAG_VERSION, storage_plugin=STORAGES[storage])
    writer.set_custom_data('rewag_drive', yaml.safe_dump(sidecar, sort_keys=False))
    writer.open()
    counts: dict[str, list[int]] = {}
    try:
        conns = {c.topic: writer.add_connection(c.topic, c.msgtype, typestore=ts,
                                                offered_qos_profiles=c.ext.offered_qos_profiles)
                 for c in ra.connections}
        last_a = None
        for conn, t_ns, raw in ra.messages():
            if t_ns > cut:
                break
            writer.write(conns[conn.topic], t_ns, raw)
            counts.setdefault(conn.topic, [0, 0])[0] += 1
            last_a = t_ns
        offset = last_a + step - rb.start_time
        for conn, t_ns, raw in rb.messages():
            msg = ts.deserialize_cdr(raw, conn.msgtype)
            _shift_headers(msg, offset)
            if conn.topic == odom:
                _transform_odom(msg, transform)
            writer.write(conns[conn.topic], t_ns + offset, ts.serialize_cdr(msg, conn.msgtype))
            counts.setdefault(conn.topic, [0, 0])[1] += 1
    except BaseException:
        writer.abort()
        raise
    writer.close()
    return {t: tuple(c) for t, c in counts.items()}, int(last_a), int(offset)


__all__ = ['SpliceError', 'SpliceInfo', 'compose_transform', 'splice_kidnap']
