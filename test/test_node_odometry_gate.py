"""A frame that arrives before its odometry waits for it (``odom_wait_s``), over loopback DDS."""

from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from ros_helpers import (
    Listener,
    diag_values,
    geolocalizer_session,
    sensor_publishers,
    wait_until_received,
)
from std_msgs.msg import Float64

from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes.geolocalizer import POSE_QOS

WAIT_S = 3.0        # odom_wait_s: long, so the held frame's wait is seen on a busy CPU


def _pose_at(lis: Listener, t: float) -> bool:
    return any(abs(cv.stamp_to_sec(m.header.stamp) - t) < 1e-6
               for _, m in lis.got['/geolocalizer/pose'])


@pytest.mark.flaky(reruns=2)   # multi-process DDS timing on a shared 2-core CPU
def test_frame_waits_for_its_odometry_then_for_at_most_odom_wait_s(tmp_path, tiny_assets):
    """Frame at t=1 s before odometry 6 m on: held, then used; with no odometry: late."""
    weights, db = tiny_assets
    params = {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 2000,
        'localizer.update_min_d': 5.0, 'localizer.init_mode': 'gaussian',
        'localizer.init_mean': [300.0, 300.0], 'localizer.init_std_m': 20.0,
        'odom_wait_s': WAIT_S, 'diagnostics_period_s': 0.2}
    with geolocalizer_session(tmp_path, params) as (_, lis, node):
        lis.subscribe(DiagnosticArray, '/diagnostics')
        lis.subscribe(PoseWithCovarianceStamped, '/geolocalizer/pose', POSE_QOS)
        img, odom, compass = sensor_publishers(lis, node)
        rgb = np.random.default_rng(0).integers(0, 256, (96, 128, 3), dtype=np.uint8)
        frame = cv.image_to_msg(rgb)
        wait_until_received(lis, {'odom': lambda: odom.publish(cv.odometry_msg(0.0, 0, 0, 0)),
                                  'compass': lambda: compass.publish(Float64(data=90.0))})
        frame.header.stamp = cv.sec_to_stamp(0.0)
        wait_until_received(lis, {'image': lambda: img.publish(frame)})
        assert lis.spin_until(lambda: _pose_at(lis, 0.0), 10), node.output()   # first update
        lis.spin_for(1.0)
        d0 = diag_values(lis)

        frame.header.stamp = cv.sec_to_stamp(1.0)
        img.publish(frame)                       # the frame first ...
        lis.spin_for(1.0)
        held = not _pose_at(lis, 1.0)
        odom.publish(cv.odometry_msg(1.0, 6.0, 0.0, 0.0))   # ... its odometry a second later
        assert lis.spin_until(lambda: _pose_at(lis, 1.0), 10), node.output()
        lis.spin_for(0.6)
        d1 = diag_values(lis)

        frame.header.stamp = cv.sec_to_stamp(2.0)
        img.publish(frame)                       # odometry never reaches this one
        assert lis.spin_until(
            lambda: int(diag_values(lis).get('frames_odom_late', 0)) >= 1, WAIT_S + 10), \
            (node.output(), diag_values(lis))
        lis.spin_for(0.6)
        d2 = diag_values(lis)

    def delta(a, b, key):
        return int(b.get(key, 0)) - int(a.get(key, 0))

    assert held, 'the frame was measured before its odometry arrived'
    assert delta(d0, d1, 'used.image') == 1, (d0, d1)          # used, with its 6 m of motion
    assert delta(d0, d1, 'skipped.image.too_little_motion') == 0, (d0, d1)
    assert int(d1['frames_odom_late']) == 0, d1
    assert float(d1['latency_last_s']) >= 0.9, d1              # it waited for the odometry
    assert int(d2['frames_odom_late']) == 1, d2
    assert delta(d1, d2, 'skipped.image.too_little_motion') == 1, (d1, d2)   # no motion at all
    assert 'measured without odometry' in node.output()
