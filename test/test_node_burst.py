"""A 30 Hz image burst while updates are slow: only the newest frame is used, latency bounded."""

from __future__ import annotations

import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from ros_helpers import (
    Listener,
    diag_values,
    private_domain,
    sensor_publishers,
    start_geolocalizer,
    wait_until_received,
)
from std_msgs.msg import Float64

from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes.geolocalizer import POSE_QOS

HZ, SECONDS = 30.0, 3.0


# Multi-process DDS timing on a shared 2-core CPU: one rerun absorbs a scheduling hiccup.
@pytest.mark.flaky(reruns=2)
def test_burst_uses_newest_frame_with_bounded_latency(tmp_path, request, tiny_assets):
    """90 frames at 30 Hz, 400k particles (> 2 frame periods per update): never queued."""
    weights, db = tiny_assets
    domain = private_domain()
    lis = Listener(domain)
    node = start_geolocalizer(domain, tmp_path, {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 400000,
        'localizer.update_min_d': 0.0, 'localizer.init_mode': 'gaussian',
        'localizer.init_mean': [300.0, 300.0], 'localizer.init_std_m': 50.0,
        'max_published_particles': 100, 'diagnostics_period_s': 0.2})
    try:
        lis.subscribe(DiagnosticArray, '/diagnostics')
        lis.subscribe(PoseWithCovarianceStamped, '/geolocalizer/pose', POSE_QOS)
        img, odom, compass = sensor_publishers(lis, node, depth=100)
        rgb = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)
        frame = cv.image_to_msg(rgb)
        # warm-up frames (no heading yet: rejected, harmless) until delivery is established
        base = wait_until_received(lis, {'image': lambda: img.publish(frame)})
        received0 = int(base['frames_received'])
        n = int(HZ * SECONDS)
        sent_at = np.zeros(n)
        t_start = time.monotonic()
        for i in range(n):
            t = i / HZ
            compass.publish(Float64(data=90.0))
            odom.publish(cv.odometry_msg(t, 0.3 * i, 0.0, 0.0))
            frame.header.stamp = cv.sec_to_stamp(t)
            img.publish(frame)
            sent_at[i] = time.monotonic()
            lis.spin_until(lambda i=i: time.monotonic() >= t_start + (i + 1) / HZ, 1.0)
        last = (n - 1) / HZ
        assert lis.spin_until(lambda: lis.got['/geolocalizer/pose'] and cv.stamp_to_sec(
            lis.got['/geolocalizer/pose'][-1][1].header.stamp) >= last - 1e-6, 20), \
            node.output()
        lis.spin_for(0.5)
        d = diag_values(lis)
    finally:
        code = node.stop()
        lis.close()
    assert code == 0, node.output()
    poses = lis.got['/geolocalizer/pose']
    used = np.array([round(cv.stamp_to_sec(m.header.stamp) * HZ) for _, m in poses])
    recv = np.array([t for t, _ in poses])
    update_s = float(d['update_median_s'])
    # Best-effort camera QoS may drop frames on a busy 2-core CPU; the node must keep taking them
    assert int(d['frames_received']) - received0 >= 0.25 * n
    assert update_s > 2.0 / HZ, update_s                       # updates are slower than frames
    assert len(used) < 0.6 * n, (len(used), update_s)
    assert int(d['frames_superseded']) >= 0.3 * n, d
    assert np.all(np.diff(used) > 0)                            # each frame used at most once
    assert used[-1] == n - 1                                    # the newest frame is used last
    # Newest only: the frame an update uses is (one of) the newest published when the previous
    # pose went out; the slack covers DDS delivery and callbacks waiting for the GIL.
    slack = 0.2 + 0.5 * update_s
    for k in range(1, len(used)):
        newest_before = int(np.searchsorted(sent_at, recv[k - 1] - slack)) - 1
        assert used[k] >= newest_before, (k, used[k], newest_before)
    # Latency (frame published -> pose received) stays below ~2 updates and does not grow.
    latency = recv - sent_at[used]
    print(f'burst: {n} frames at {HZ:.0f} Hz, {len(used)} updates (median {update_s:.3f} s), '
          f"{d['frames_superseded']} superseded, latency median {np.median(latency):.3f} s "
          f'max {latency.max():.3f} s')
    bound = 2.0 * update_s + 0.5
    assert latency[1:].max() < bound, (latency.round(3), update_s)   # [0]: cold start
    third = max(1, len(latency) // 3)
    assert latency[-third:].mean() < latency[:third].mean() + update_s + 0.2, latency.round(3)
    assert float(d['latency_mean_s']) < bound
