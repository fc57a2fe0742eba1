"""
Helpers for the multi-process ROS tests: per-test DDS domains, a listener node, tiny bags.

Every test gets its own ``ROS_DOMAIN_ID`` (a `DomainLease`: no two runs share one) and its own
rclpy `Context`, so tests never see each other's traffic; node and bag player run as separate
processes over loopback DDS (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``). The processes and the
listener are the live-run harness the demo and the fuzz benchmark use too
(`rewag_ros.tools.live_run`), run from the repository.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from rewag_ros.nodes.dds_domain import DomainLease
from rewag_ros.tools import live_run
from rewag_ros.tools.live_run import console  # noqa: F401 - the tests import it from here

REPO = Path(__file__).resolve().parents[1]


_LEASES: list[DomainLease] = []


def private_domain() -> int:
    """Lease a ROS domain id no other run on this machine holds; freed after the test."""
    lease = DomainLease()
    _LEASES.append(lease)
    return lease.domain


def release_domains() -> None:
    """Free the domains the current test took."""
    while _LEASES:
        _LEASES.pop().release()


def ros_env(domain: int) -> dict[str, str]:
    """Environment for a child process on ``domain``, loopback discovery only."""
    return live_run.ros_env(domain, REPO)


class Proc(live_run.Proc):
    """A child process on ``domain`` with its output in ``log`` (`live_run.Proc`)."""

    def __init__(self, cmd: list[str], domain: int, log: Path):
        super().__init__(cmd, ros_env(domain), log, cwd=REPO)


class Listener(live_run.Listener):
    """The test's rclpy node on ``domain`` (`live_run.Listener`)."""

    def __init__(self, domain: int, name: str = 'test_listener'):
        super().__init__(domain, name)


def start_geolocalizer(domain: int, tmp: Path, params: dict, name: str = 'geo') -> Proc:
    """Start the geolocalizer process with ``params`` (dotted names) in a params file."""
    return live_run.start_geolocalizer(domain, tmp, params, name, cwd=REPO, pythonpath=REPO)


@contextmanager
def geolocalizer_session(tmp: Path, params: dict, name: str = 'geo'
                         ) -> Iterator[tuple[int, Listener, Proc]]:
    """
    Yield ``(domain, listener, node)``: a private domain, its listener and a geolocalizer.

    On leaving, the node is stopped and the listener closed (also on a failure inside); after
    a body that passed, the node must have exited with 0 and without a traceback.
    """
    domain = private_domain()
    lis = Listener(domain)
    node = start_geolocalizer(domain, tmp, params, name)
    try:
        yield domain, lis, node
    finally:
        code = node.stop()
        lis.close()
    out = node.output()
    assert code == 0 and 'Traceback' not in out, out


diag_values = live_run.latest_diagnostics


def assert_accounted(d: dict, kinds) -> None:
    """received.<kind> == used + superseded + rejected.* + skipped.* in /diagnostics values."""
    for kind in kinds:
        parts = [int(d.get(f'used.{kind}', 0)), int(d.get(f'superseded.{kind}', 0))]
        parts += [int(v) for k, v in d.items()
                  if k.startswith((f'rejected.{kind}.', f'skipped.{kind}.'))]
        assert int(d[f'received.{kind}']) == sum(parts), (kind, d)


def sensor_publishers(listener: Listener, node: Proc, depth: int = 10) -> tuple:
    """
    Return publishers of the node's inputs ``(image, odom, compass)`` once it is active.

    Needs ``/diagnostics`` subscribed. Waits (up to 10 s) until the node has matched all three.
    """
    from nav_msgs.msg import Odometry
    from sensor_msgs.msg import Image
    from std_msgs.msg import Float64
    pubs = (listener.publisher(Image, '/camera/image_raw', depth),
            listener.publisher(Odometry, '/odom', depth),
            listener.publisher(Float64, '/compass/bearing_deg', depth))
    assert listener.spin_until(lambda: diag_values(listener).get('state') == 'active', 30), \
        node.output()
    listener.spin_until(lambda: all(p.get_subscription_count() for p in pubs), 10)
    return pubs


def write_tiny_bag(path: Path, storage: str = 'mcap', n: int = 20, hz: float = 10.0) -> Path:
    """
    Write a small bag: rgb8 images, odometry, compass Float64 and one unknown type.

    Message ``i`` has stamp/bag time ``i / hz`` s; image pixel [0, 0] = (i, 2i, 3i) mod 256,
    odometry x = i, compass bearing = 10 i degrees.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg('int32 value', 'not_installed_pkg/msg/Thing'))
    T = ts.types
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        c_img = w.add_connection('/camera/image_raw', 'sensor_msgs/msg/Image', typestore=ts)
        c_odom = w.add_connection('/odom', 'nav_msgs/msg/Odometry', typestore=ts)
        c_cmp = w.add_connection('/compass/bearing_deg', 'std_msgs/msg/Float64', typestore=ts)
        c_unk = w.add_connection('/thing', 'not_installed_pkg/msg/Thing', typestore=ts)
        for i in range(n):
            t = i / hz
            sec, nsec = int(t), round((t - int(t)) * 1e9)
            stamp = T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec)
            hdr = T['std_msgs/msg/Header'](stamp=stamp, frame_id='camera')
            px = np.zeros((4, 6, 3), np.uint8)
            px[0, 0] = (i % 256, (2 * i) % 256, (3 * i) % 256)
            img = T['sensor_msgs/msg/Image'](header=hdr, height=4, width=6, encoding='rgb8',
                                             is_bigendian=0, step=18, data=px.reshape(-1))
            odom_hdr = T['std_msgs/msg/Header'](stamp=stamp, frame_id='odom')
            P = T['geometry_msgs/msg/Point'](x=float(i), y=0.0, z=0.0)
            Q = T['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=math.sin(0.05 * i),
                                                  w=math.cos(0.05 * i))
            pose = T['geometry_msgs/msg/PoseWithCovariance'](
                pose=T['geometry_msgs/msg/Pose'](position=P, orientation=Q),
                covariance=np.zeros(36))
            V = T['geometry_msgs/msg/Vector3']
            twist = T['geometry_msgs/msg/TwistWithCovariance'](
                twist=T['geometry_msgs/msg/Twist'](linear=V(x=0.0, y=0.0, z=0.0),
                                                   angular=V(x=0.0, y=0.0, z=0.0)),
                covariance=np.zeros(36))
            odom = T['nav_msgs/msg/Odometry'](header=odom_hdr, child_frame_id='base_link',
                                              pose=pose, twist=twist)
            t_ns = round(t * 1e9)
            w.write(c_img, t_ns, ts.serialize_cdr(img, 'sensor_msgs/msg/Image'))
            w.write(c_odom, t_ns, ts.serialize_cdr(odom, 'nav_msgs/msg/Odometry'))
            w.write(c_cmp, t_ns, ts.serialize_cdr(T['std_msgs/msg/Float64'](data=10.0 * i),
                                                  'std_msgs/msg/Float64'))
            w.write(c_unk, t_ns, ts.serialize_cdr(T['not_installed_pkg/msg/Thing'](value=i),
                                                  'not_installed_pkg/msg/Thing'))
    return path


_TINY_ASSETS: dict[float, tuple[Path, Path]] = {}


class TinySource:
    """A deterministic procedural satellite source (bounds, geo_origin, render_satellite)."""

    def __init__(self, size_m: float = 600.0, seed: int = 0):
        self.bounds = (0.0, 0.0, float(size_m), float(size_m))
        self.geo_origin = (47.3769, 8.5417)
        rng = np.random.default_rng(seed)
        self._tex = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
        self._size = float(size_m)

    def describe(self) -> dict:
        """Metadata stored in the tile DB."""
        return {'type': 'TinySource', 'size_m': self._size}

    def render_satellite(self, xmin, ymin, xmax, ymax, px):
        """North-up (px, px, 3) uint8 crop of the tiled texture."""
        xs = np.linspace(xmin, xmax, px, endpoint=False)
        ys = np.linspace(ymax, ymin, px, endpoint=False)
        ix = (np.floor(xs / 10.0).astype(int)) % 64
        iy = (np.floor(ys / 10.0).astype(int)) % 64
        return self._tex[iy[:, None], ix[None, :]]


def make_tiny_assets(out: Path, size_m: float = 600.0) -> tuple[Path, Path]:
    """
    Random-init tiny model (.safetensors) + its tile DB over a `TinySource`.

    Built once per test process (the first ``out`` is reused by later callers).
    """
    from rewag_ros.maps.tile_db_builder import DbBuildConfig
    from rewag_ros.maps.tile_db_builder import build as build_db
    from rewag_ros.model import build_model, save_model

    key = float(size_m)
    if key in _TINY_ASSETS and all(p.exists() for p in _TINY_ASSETS[key]):
        return _TINY_ASSETS[key]
    weights, db = Path(out) / 'tiny.safetensors', Path(out) / 'tiny_db'
    if not (weights.is_file() and (db / 'db.yaml').is_file()):
        model = build_model({'backbone': 'tiny'}, seed=0)
        save_model(model, weights)
        build_db(TinySource(size_m), model, db, DbBuildConfig(show_progress=False),
                 weights_path=weights)
    _TINY_ASSETS[key] = (weights, db)
    return weights, db


def wait_until_received(listener: Listener, publishers: dict, timeout_s: float = 30.0) -> dict:
    """
    Publish warm-up messages until the node's diagnostics count each input kind as received.

    ``publishers`` maps a diagnostics kind (``'image'``, ``'odom'``, ``'compass'``) to a
    zero-argument function publishing one harmless message of it. A publisher can see the
    node's subscription before the node has matched the publisher, so messages sent right after
    ``get_subscription_count()`` turns positive may still be lost; tests that count deliveries
    wait here first. Returns the diagnostics values at the end (the counting baseline).
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        d = diag_values(listener)
        if all(int(d.get(f'received.{kind}', 0)) >= 1 for kind in publishers):
            return d
        for publish in publishers.values():
            publish()
        listener.spin_for(0.2)
    raise AssertionError(f'node never counted {sorted(publishers)} within {timeout_s} s: '
                         f'{diag_values(listener)}')
