"""
Fuzz benchmark: flood a running ``geolocalizer`` with malformed messages of every kind.

``rewag bench node`` (or ``python -m rewag_ros.tools.fuzz_benchmark``) starts the node as a
separate process (loopback DDS, its own domain), publishes ``--count`` (default 10,000) malformed
messages cycling through every malformation in `MALFORMATIONS` (bad encodings, step/data size
mismatches, zero/absurd sizes, NaN/inf odometry/heading/initial poses, bad quaternions, wrong
frames, bad covariances, time running backwards, frames before any heading), then checks the
node is alive, reads its ``/diagnostics`` reject counters and reports how many were counted per
reason, the publish rate and the node's CPU-side handling rate. Writes ``fuzz_benchmark.json``.
The same generators feed ``test/test_node_fuzz.py`` (>= 1,000 messages).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Float64

from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes import spinning

HELP = 'flood a geolocalizer process with >= 10,000 malformed messages; count what it rejects'

# topic key -> (message type, topic the node subscribes by default)
TOPICS: dict[str, tuple[type, str]] = {
    'image': (Image, '/camera/image_raw'),
    'camera_info': (CameraInfo, '/camera/camera_info'),
    'odom': (Odometry, '/odom'),
    'compass': (Float64, '/compass/bearing_deg'),
    'initialpose': (PoseWithCovarianceStamped, '/initialpose'),
}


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


# name -> (topic key, diagnostics reason, factory(rng, i) -> message)
MALFORMATIONS: dict[str, tuple[str, str, Callable]] = {
    'image_encoding': ('image', 'encoding', _bad_encoding),
    'image_truncated': ('image', 'size_mismatch', _truncated),
    'image_step': ('image', 'size_mismatch', _step_too_small),
    'image_zero': ('image', 'size', _zero_size),
    'image_absurd': ('image', 'size', _absurd_size),
    'image_stamp': ('image', 'stamp', _bad_stamp),
    'camera_info_k': ('camera_info', None, _bad_k),
    'odom_non_finite': ('odom', 'non_finite', _odom_nan),
    'odom_quaternion': ('odom', None, _odom_bad_quat),
    'compass_bad': ('compass', None, _compass_bad),
    'initialpose_bad': ('initialpose', None, _initialpose_bad),
}


def fuzz_stream(n: int, seed: int = 0) -> Iterator[tuple[str, str, object]]:
    """``n`` malformed messages ``(malformation name, topic key, msg)``, cycling every kind."""
    rng = np.random.default_rng(seed)
    names = list(MALFORMATIONS)
    for i in range(n):
        name = names[i % len(names)]
        key, _, make = MALFORMATIONS[name]
        yield name, key, make(rng, i // len(names))


def publish_fuzz(node, n: int, seed: int = 0, pace_s: float = 0.0005,
                 spin: Callable[[], None] | None = None,
                 settle_s: float = 1.5) -> dict[str, int]:
    """
    Publish ``n`` malformed messages from rclpy ``node``; return counts per topic key.

    A new publisher sees the subscription (``get_subscription_count``) before the subscriber
    has matched it, and messages sent in between are lost; ``settle_s`` of spinning after the
    match lets both sides finish discovery so every message counts.
    """
    from rclpy.qos import QoSProfile
    pubs = {k: node.create_publisher(t, topic, QoSProfile(depth=1000))
            for k, (t, topic) in TOPICS.items()}
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not all(
            p.get_subscription_count() > 0 for p in pubs.values()):
        (spin or (lambda: time.sleep(0.05)))()
    settle_end = time.monotonic() + settle_s
    while time.monotonic() < settle_end:
        (spin or (lambda: time.sleep(0.05)))()
    sent: dict[str, int] = {}
    for _, key, msg in fuzz_stream(n, seed):
        pubs[key].publish(msg)
        sent[key] = sent.get(key, 0) + 1
        if pace_s:
            time.sleep(pace_s)
    return sent


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``rewag bench node``."""
    parser.add_argument('--count', type=int, default=10000, help='malformed messages')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--weights', type=Path, default=None,
                        help='weights for the node (default: a random-init tiny model)')
    parser.add_argument('--db', type=Path, default=None, help='tile DB matching --weights')
    parser.add_argument('--out', type=Path, default=Path('runs/bench_node'))


def _tiny_assets(out: Path) -> tuple[Path, Path]:
    from rewag_ros.maps.tile_db_builder import DbBuildConfig
    from rewag_ros.maps.tile_db_builder import build as build_db
    from rewag_ros.model import build_model, save_model

    class _Flat:
        bounds = (0.0, 0.0, 300.0, 300.0)
        geo_origin = (47.0, 8.0)

        def render_satellite(self, xmin, ymin, xmax, ymax, px):
            return np.full((px, px, 3), 128, np.uint8)

    weights, db = out / 'tiny.safetensors', out / 'tiny_db'
    model = build_model({'backbone': 'tiny'}, seed=0)
    save_model(model, weights)
    build_db(_Flat(), model, db, DbBuildConfig(show_progress=False),
             weights_path=weights)
    return weights, db


def run(ns: argparse.Namespace) -> int:
    """Run the benchmark; print the summary and write ``<out>/fuzz_benchmark.json``."""
    import rclpy
    import yaml
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    from rewag_ros.nodes.diagnostics import values_of
    from rewag_ros.nodes.parameters import (
        geolocalizer_specs,
        localizer_config_class,
        params_yaml_dict,
    )

    out = Path(ns.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix='rewag_fuzz_'))
    weights, db = (ns.weights, ns.db) if ns.weights else _tiny_assets(tmp)
    params = tmp / 'params.yaml'
    params.write_text(yaml.safe_dump(params_yaml_dict(
        geolocalizer_specs(localizer_config_class()),
        {'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 2000,
         'diagnostics_period_s': 0.25})))
    from rewag_ros.nodes.dds_domain import DomainLease
    domain = DomainLease().domain   # held until this process exits
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    log = open(out / 'geolocalizer.log', 'w')  # noqa: SIM115 - closed below
    proc = subprocess.Popen([sys.executable, '-m', 'rewag_ros.nodes.geolocalizer', '--ros-args',
                             '--params-file', str(params)], env=env, stdout=log,
                            stderr=subprocess.STDOUT)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=domain)
    node = rclpy.create_node('fuzz_benchmark', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    diag: list = []
    node.create_subscription(DiagnosticArray, '/diagnostics', lambda m: diag.append(m), 10)

    def spin_until(pred, timeout):
        return spinning.spin_until(ex, pred, timeout)

    try:
        if not spin_until(lambda: diag and values_of(diag[-1]).get('state') == 'active', 60):
            print('geolocalizer did not become active; see', out / 'geolocalizer.log')
            return 1
        t0 = time.monotonic()
        sent = publish_fuzz(node, ns.count, ns.seed, pace_s=0.0005,
                            spin=lambda: ex.spin_once(timeout_sec=0.05))
        t_pub = time.monotonic() - t0
        total = sum(sent.values())
        last = [-1, time.monotonic()]

        def settled():  # rejected_total unchanged for 1 s
            n = int(values_of(diag[-1]).get('rejected_total', 0))
            if n != last[0]:
                last[:] = [n, time.monotonic()]
            return n >= total or time.monotonic() - last[1] > 1.0
        spin_until(settled, 60)
        t_all = time.monotonic() - t0
        spin_until(lambda: False, 0.6)
        vals = values_of(diag[-1])
        alive = proc.poll() is None
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    rejected = {k: int(v) for k, v in vals.items() if k.startswith('rejected.')}
    counted = int(vals.get('rejected_total', 0))
    received = int(vals.get('received_total', 0))
    result = {'sent': total, 'sent_per_topic': sent, 'received_by_node': received,
              'counted_rejects': counted, 'rejected_of_received': counted / max(received, 1),
              'counted_fraction': counted / max(total, 1), 'rejected': rejected,
              'publish_s': t_pub, 'publish_rate_hz': total / max(t_pub, 1e-9),
              'until_all_counted_s': t_all, 'node_alive': alive,
              'node_exit_code': proc.returncode, 'seed': ns.seed}
    (out / 'fuzz_benchmark.json').write_text(json.dumps(result, indent=2))
    print(f'sent {total} malformed messages in {t_pub:.1f} s ({total / t_pub:.0f} msg/s); '
          f'the node received {received} (images use best-effort sensor-data QoS, so some '
          f'are dropped by DDS) and rejected+counted {counted} '
          f'({100 * counted / max(received, 1):.1f} % of received) within {t_all:.1f} s; '
          f'alive during the flood: {alive}; exit code after SIGINT {proc.returncode}')
    for k, v in sorted(rejected.items()):
        print(f'  {k:40s} {v}')
    print('wrote', out / 'fuzz_benchmark.json')
    return 0 if alive and counted == received > 0 else 1


def main() -> int:
    """``python -m rewag_ros.tools.fuzz_benchmark``."""
    parser = argparse.ArgumentParser(description=HELP)
    add_arguments(parser)
    return run(parser.parse_args())


if __name__ == '__main__':
    sys.exit(main())
