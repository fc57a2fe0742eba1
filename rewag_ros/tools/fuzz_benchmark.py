"""
Fuzz benchmark: flood a running ``geolocalizer`` with malformed messages of every kind.

``rewag bench node`` (or ``python -m rewag_ros.tools.fuzz_benchmark``) starts the node as a
separate process (loopback DDS, its own domain) once per input profile of
`rewag_ros.tools.fuzz_messages.PROFILES` (``raw``: Image + compass; ``robot``: JPEG/PNG
CompressedImage + magnetometer + Imu), publishes its share of ``--count`` (default 10,000 in
all) malformed messages cycling through every malformation of the profile (bad encodings,
step/data size mismatches, zero/absurd sizes, corrupt/truncated compressed payloads and other
codecs, bad K and distortion arrays, NaN/inf odometry/heading/field/initial poses, bad
quaternions, wrong frames, bad covariances), then checks the node is alive, reads its
``/diagnostics`` and reports how many were rejected per reason, whether every received message
is accounted for (received = used + superseded + rejected + skipped), the publish rate and the
time until all were counted. Writes ``fuzz_benchmark.json``. The same generators feed
``test/test_node_fuzz.py``.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from rewag_ros.nodes import spinning
from rewag_ros.tools.fuzz_messages import PROFILES, TOPICS, fuzz_stream

HELP = ('flood a geolocalizer process with >= 10,000 malformed messages (raw and compressed '
        'images, distortion, magnetometer, ...); count and account for each')


def publish_fuzz(node, n: int, seed: int = 0, pace_s: float = 0.0005,
                 spin: Callable[[], None] | None = None,
                 settle_s: float = 1.5, profile: str = 'raw') -> dict[str, int]:
    """
    Publish ``n`` malformed messages of input ``profile`` from rclpy ``node``; count per kind.

    A new publisher sees the subscription (``get_subscription_count``) before the subscriber
    has matched it, and messages sent in between are lost; ``settle_s`` of spinning after the
    match lets both sides finish discovery so every message counts. Returns the number sent
    per diagnostics input kind (``'image'`` for raw and compressed frames alike).
    """
    from rclpy.qos import QoSProfile
    pubs = {k: node.create_publisher(TOPICS[k][0], TOPICS[k][1], QoSProfile(depth=1000))
            for k in PROFILES[profile][0]}
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline and not all(
            p.get_subscription_count() > 0 for p in pubs.values()):
        (spin or (lambda: time.sleep(0.05)))()
    settle_end = time.monotonic() + settle_s
    while time.monotonic() < settle_end:
        (spin or (lambda: time.sleep(0.05)))()
    sent: dict[str, int] = {}
    for _, mal, msg in fuzz_stream(n, seed, profile):
        pubs[mal.topic].publish(msg)
        sent[mal.kind] = sent.get(mal.kind, 0) + 1
        if pace_s:
            time.sleep(pace_s)
    return sent


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``rewag bench node``."""
    parser.add_argument('--count', type=int, default=10000,
                        help='malformed messages in all, split between the profiles')
    parser.add_argument('--profiles', default='raw,robot',
                        help="input profiles to flood, comma-separated: 'raw' (Image + "
                             "compass), 'robot' (CompressedImage + magnetometer + Imu)")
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


def _run_profile(ns, profile: str, count: int, weights: Path, db: Path, out: Path) -> dict:
    """Start one node listening with ``profile``, flood it with ``count`` messages, report."""
    from diagnostic_msgs.msg import DiagnosticArray

    from rewag_ros.nodes.dds_domain import DomainLease
    from rewag_ros.nodes.diagnostics import values_of
    from rewag_ros.tools.live_run import Listener, start_geolocalizer

    lease = DomainLease()
    lis = Listener(lease.domain, 'fuzz_benchmark')
    node, ex = lis.node, lis.executor
    diag: list = []
    lis.subscribe(DiagnosticArray, '/diagnostics', on_msg=diag.append)
    proc = start_geolocalizer(lease.domain, out, {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 2000,
        'diagnostics_period_s': 0.25, **PROFILES[profile][1]}, name=f'geolocalizer_{profile}')
    log = proc.log

    def spin_until(pred, timeout):
        return spinning.spin_until(ex, pred, timeout)

    try:
        if not spin_until(lambda: diag and values_of(diag[-1]).get('state') == 'active', 60):
            return {'profile': profile, 'error': f'not active; see {log}'}
        t0 = time.monotonic()
        sent = publish_fuzz(node, count, ns.seed, pace_s=0.0005,
                            spin=lambda: ex.spin_once(timeout_sec=0.05), profile=profile)
        t_pub = time.monotonic() - t0
        last = [-1, time.monotonic()]

        def settled():  # everything received is counted, and no count moved for 1 s
            v = values_of(diag[-1])
            n = int(v.get('received_total', 0))
            if n != last[0]:
                last[:] = [n, time.monotonic()]
            return (int(v.get('in_flight_total', 1)) == 0
                    and time.monotonic() - last[1] > 1.0)
        spin_until(settled, 60)
        t_all = time.monotonic() - t0
        spin_until(lambda: False, 0.6)
        vals = values_of(diag[-1])
        alive = proc.p.poll() is None
    finally:
        exit_code = proc.stop(timeout=15)
        lis.close()
        lease.release()
    total = sum(sent.values())
    outcome = {k: int(vals.get(f'{k}_total', 0))
               for k in ('received', 'used', 'superseded', 'rejected', 'skipped')}
    return {'profile': profile, 'sent': total, 'sent_per_kind': sent, **outcome,
            'accounted': outcome['received'] == sum(v for k, v in outcome.items()
                                                    if k != 'received'),
            'rejected_by_reason': {k: int(v) for k, v in vals.items()
                                   if k.startswith('rejected.')},
            'publish_s': t_pub, 'publish_rate_hz': total / max(t_pub, 1e-9),
            'until_all_counted_s': t_all, 'node_alive': alive,
            'node_exit_code': exit_code}


def run(ns: argparse.Namespace) -> int:
    """Run the benchmark; print the summary and write ``<out>/fuzz_benchmark.json``."""
    out = Path(ns.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix='rewag_fuzz_'))
    weights, db = (ns.weights, ns.db) if ns.weights else _tiny_assets(tmp)
    profiles = [p for p in ns.profiles.split(',') if p]
    results = []
    for i, profile in enumerate(profiles):
        share = ns.count // len(profiles) + int(i < ns.count % len(profiles))
        results.append(_run_profile(ns, profile, share, weights, db, out))
    (out / 'fuzz_benchmark.json').write_text(json.dumps(
        {'seed': ns.seed, 'count': ns.count, 'profiles': results}, indent=2))
    ok = True
    for r in results:
        if 'error' in r:
            print(f"[{r['profile']}] {r['error']}")
            ok = False
            continue
        print(f"[{r['profile']}] sent {r['sent']} malformed messages in {r['publish_s']:.1f} s "
              f"({r['publish_rate_hz']:.0f} msg/s); the node received {r['received']} (images "
              f"use best-effort sensor-data QoS: DDS may drop some) and rejected "
              f"{r['rejected']}, used {r['used']}, skipped {r['skipped']}, superseded "
              f"{r['superseded']} (all accounted for: {r['accounted']}) within "
              f"{r['until_all_counted_s']:.1f} s; alive during the flood: {r['node_alive']}; "
              f"exit code after SIGINT {r['node_exit_code']}")
        for k, v in sorted(r['rejected_by_reason'].items()):
            print(f'  {k:44s} {v}')
        ok = ok and r['node_alive'] and r['accounted'] and r['node_exit_code'] == 0 \
            and r['rejected'] == r['received'] > 0
    print('wrote', out / 'fuzz_benchmark.json')
    return 0 if ok else 1


def main() -> int:
    """``python -m rewag_ros.tools.fuzz_benchmark``."""
    parser = argparse.ArgumentParser(description=HELP)
    add_arguments(parser)
    return run(parser.parse_args())


if __name__ == '__main__':
    sys.exit(main())
