"""Fuzz: >= 1,000 malformed messages of every kind, then a valid drive; the node survives."""

from __future__ import annotations

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from nav_msgs.msg import Odometry
from ros_helpers import (
    assert_accounted,
    diag_values,
    geolocalizer_session,
    wait_until_received,
)
from sensor_msgs.msg import Image
from std_msgs.msg import Float64

from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes.geolocalizer import POSE_QOS
from rewag_ros.tools.fuzz_benchmark import publish_fuzz
from rewag_ros.tools.fuzz_messages import malformations

N_FUZZ = 1100


def _change(lis, transition_id):
    req = ChangeState.Request()
    req.transition = Transition(id=transition_id)
    res = lis.call(ChangeState, '/geolocalizer/change_state', request=req)
    assert res is not None and res.success


# Multi-process DDS timing on a shared 2-core CPU: one rerun absorbs a scheduling hiccup.
@pytest.mark.flaky(reruns=2)
def test_fuzz_then_valid_drive(tmp_path, request, tiny_assets):
    """
    Every malformation is rejected and counted by reason; afterwards the node still tracks.

    Over the whole run every received message is accounted for, per input kind: received =
    used + superseded + rejected + skipped.
    """
    weights, db = tiny_assets
    params = {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 2000,
        'diagnostics_period_s': 0.2, 'warn_throttle_s': 2.0}
    with geolocalizer_session(tmp_path, params) as (_, lis, node):
        lis.subscribe(DiagnosticArray, '/diagnostics')
        lis.subscribe(PoseWithCovarianceStamped, '/geolocalizer/pose', POSE_QOS)
        img = lis.publisher(Image, '/camera/image_raw', 100)
        odom = lis.publisher(Odometry, '/odom', 100)
        compass = lis.publisher(Float64, '/compass/bearing_deg', 100)
        init = lis.publisher(PoseWithCovarianceStamped, '/initialpose', 10)
        assert lis.spin_until(lambda: diag_values(lis).get('state') == 'active', 30), \
            node.output()
        lis.spin_until(lambda: img.get_subscription_count() and odom.get_subscription_count()
                       and compass.get_subscription_count(), 10)
        frame = cv.image_to_msg(np.full((96, 128, 3), 100, np.uint8), cv.sec_to_stamp(0.5))
        # Deliveries are counted below, so first make sure each input is really connected
        # (images first: before any heading they are rejected, as the next step expects).
        wait_until_received(lis, {'image': lambda: img.publish(frame)})
        wait_until_received(
            lis, {'odom': lambda: odom.publish(cv.odometry_msg(0.0, 0.0, 0.0, 0.0))})

        # frames before any heading
        for _ in range(5):
            img.publish(frame)
            lis.spin_for(0.02)
        wait_until_received(lis, {'compass': lambda: compass.publish(Float64(data=90.0))})
        # messages while inactive
        _change(lis, Transition.TRANSITION_DEACTIVATE)
        for _ in range(5):
            odom.publish(cv.odometry_msg(0.5, 0.0, 0.0, 0.0))
            compass.publish(Float64(data=90.0))
        lis.spin_for(0.5)
        _change(lis, Transition.TRANSITION_ACTIVATE)

        # the flood, 6 ms apart: at 3 ms about half the runs on 2026-12-15 (a slow day for this
        # 2-core machine) counted only 68-73 % of the reliable odometry messages; a 4 s discovery
        # settle did not help, a slower pace did (3/3), so the node's input queue fell behind
        sent = publish_fuzz(lis.node, N_FUZZ, seed=1, pace_s=0.006)
        assert sum(sent.values()) == N_FUZZ
        # time running backwards (a looping bag)
        odom.publish(cv.odometry_msg(100.0, 0.0, 0.0, 0.0))
        lis.spin_for(0.1)
        odom.publish(cv.odometry_msg(10.0, 0.0, 0.0, 0.0))
        lis.spin_for(1.0)
        assert node.p.poll() is None, node.output()

        # a valid drive: start at (300, 300), drive 60 m east, a frame every 6 m
        init.publish(cv.initialpose_msg(300.0, 300.0, 0.0, np.eye(2) * 4.0, 0.01))
        lis.spin_for(0.5)
        n_pose0 = len(lis.got['/geolocalizer/pose'])
        for i in range(61):
            t = 20.0 + i * 0.2
            compass.publish(Float64(data=90.0))
            odom.publish(cv.odometry_msg(t, float(i), 0.0, 0.0))
            if i % 6 == 0:
                lis.spin_for(0.05)
                frame.header.stamp = cv.sec_to_stamp(t)
                img.publish(frame)
            lis.spin_for(0.03)
        # Images are best-effort: on a loaded CPU DDS may drop the last one, so it is re-sent
        # (same stamp, as a camera would keep streaming) until its pose comes back.
        for _ in range(20):
            if lis.spin_until(
                    lambda: lis.got['/geolocalizer/pose']
                    and cv.stamp_to_sec(lis.got['/geolocalizer/pose'][-1][1].header.stamp)
                    == 32.0, 3):
                break
            img.publish(frame)
        assert cv.stamp_to_sec(lis.got['/geolocalizer/pose'][-1][1].header.stamp) == 32.0
        assert lis.spin_until(lambda: diag_values(lis).get('in_flight_total') == '0', 10)
        lis.spin_for(0.5)
        d = diag_values(lis)
    out = node.output()
    # 11 frames; newest-only may skip several while an update runs on a loaded CPU
    assert len(lis.got['/geolocalizer/pose']) - n_pose0 >= 2
    mean, _cov = cv.pose_covariance_from_msg(lis.got['/geolocalizer/pose'][-1][1])
    assert np.hypot(mean[0] - 360.0, mean[1] - 300.0) < 10.0, (mean, d)

    rejected = {k: int(v) for k, v in d.items() if k.startswith('rejected.')}
    for name, mal in malformations('raw').items():
        keys = [k for k in rejected if k.startswith(f'rejected.{mal.kind}.')
                and (mal.reason is None or k == f'rejected.{mal.kind}.{mal.reason}')]
        assert keys, (name, rejected)
    for key in ('odom.inactive', 'compass.inactive', 'odom.time_jump'):
        assert rejected.get(f'rejected.{key}', 0) >= 1, (key, rejected)
    assert int(d.get('skipped.image.no_heading', 0)) >= 1, d
    _assert_accounted(d)
    # reliable inputs lose (almost) nothing; best-effort images may be dropped by DDS
    for kind in ('odom', 'compass', 'initialpose'):
        got = sum(v for k, v in rejected.items() if k.startswith(f'rejected.{kind}.')
                  and not k.endswith(('.inactive', '.time_jump')))
        assert got >= 0.9 * sent[kind], (kind, got, sent[kind])
    # Image and camera_info ride the sensor-data QoS (best effort, depth 5): how many survive
    # DDS depends on the load of the machine (30-60 % seen on a 2-core runner), so they get a
    # floor that only a node dropping them wholesale would miss; each reason is checked above.
    best_effort = sum(v for k, v in rejected.items()
                      if k.startswith(('rejected.image.', 'rejected.camera_info.')))
    assert best_effort >= 0.15 * (sent['image'] + sent['camera_info']), (best_effort, sent)
    assert int(d['time_jumps']) >= 1
    assert 'rejected image (encoding' in out      # throttled warnings were logged
    assert out.count('rejected image (encoding') < 20


def _assert_accounted(d: dict) -> None:
    """received.<kind> == used + superseded + rejected.* + skipped.* for every kind, and totals."""
    kinds = {k.split('.')[1] for k in d if k.startswith('received.')}
    assert {'image', 'odom', 'compass', 'initialpose', 'camera_info'} <= kinds, d
    assert_accounted(d, kinds)
    assert int(d['received_total']) == sum(int(d[f'{k}_total']) for k in (
        'used', 'superseded', 'rejected', 'skipped')), d
    assert int(d['used.image']) >= 2 and int(d['used.odom']) >= 60, d
