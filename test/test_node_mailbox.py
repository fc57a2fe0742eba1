"""The node's hand-off (typed mailbox events, newest frame) and its health counters."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from rewag_ros.localization.motion import MotionModel
from rewag_ros.localization.particle_filter import ParticleFilter
from rewag_ros.nodes.diagnostics import Health
from rewag_ros.nodes.scheduler import (
    CameraYaw,
    Frame,
    Heading,
    InitialPose,
    Mailbox,
    Odom,
    OdometryGate,
    Reinitialize,
    ResetBaseline,
    Work,
)


def _frame(t: float, received: float | None = None) -> Frame:
    received = time.monotonic() if received is None else received
    return Frame(np.zeros((4, 4, 3), np.uint8), None, t, received)


def test_gate_holds_the_frame_until_odometry_reaches_its_stamp():
    """Events up to the stamp go before the update, later ones after; the frame waits."""
    gate = OdometryGate(wait_s=1.0)
    early = [Odom(0.9, 0, 0, 0), Heading(0.95, 0.1, 'compass'), CameraYaw(0.2, None)]
    assert gate.add(Work(early, _frame(1.0, received=10.0), False)) is None
    assert gate.timeout(10.2, idle=0.5) == pytest.approx(0.5)
    assert gate.timeout(10.7, idle=0.5) == pytest.approx(0.3)   # the deadline, not idle
    before, frame, after = gate.release(10.2)
    assert before == early and frame is None and after == []    # applied now, frame held
    late = [Odom(1.0, 1, 0, 0), Odom(1.1, 2, 0, 0), Heading(1.1, 0.2, 'compass')]
    gate.add(Work(late, None, False))
    before, frame, after = gate.release(10.3)
    assert before == late[:1] and frame.stamp_s == 1.0 and after == late[1:]
    assert not gate.late
    assert gate.release(10.4) == ([], None, [])
    assert gate.timeout(10.4, idle=0.5) == 0.5


def test_gate_releases_after_wait_s_and_a_newer_frame_keeps_the_deadline():
    """No odometry: released late after wait_s; replacing the held frame returns it."""
    gate = OdometryGate(wait_s=1.0)
    gate.add(Work([Odom(0.5, 0, 0, 0)], _frame(1.0, received=10.0), False))
    assert gate.release(10.5)[1] is None
    replaced = gate.add(Work([], _frame(2.0, received=10.8), False))
    assert replaced.stamp_s == 1.0                  # the caller counts it superseded
    assert gate.release(10.9)[1] is None
    assert gate.timeout(10.9, idle=0.5) == pytest.approx(0.1)   # from the first frame's receipt
    before, frame, after = gate.release(11.0)
    assert before == [] and frame.stamp_s == 2.0 and after == [] and gate.late
    gate.add(Work([], _frame(3.0, received=20.0), False))
    assert gate.release(20.0, force=True)[1].stamp_s == 3.0     # a no-motion request
    assert not gate.late
    zero = OdometryGate(wait_s=0.0)                 # odom_wait_s 0: measured at once
    zero.add(Work([], _frame(1.0, received=5.0), False))
    assert zero.release(5.0)[1] is not None and not zero.late


def test_events_come_out_in_order_with_only_the_newest_frame():
    """Events keep their order and types; of three frames only the last is handed over."""
    mail = Mailbox()
    events = [Odom(1.0, 2.0, 3.0, 0.1), Heading(1.0, 0.5, 'compass'), CameraYaw(0.2, None),
              InitialPose(np.zeros(3), np.eye(3)), Reinitialize(), ResetBaseline()]
    for ev in events:
        assert mail.push(ev) is None
    assert mail.put_frame(_frame(1.0)) is None
    replaced = mail.put_frame(_frame(2.0))
    assert replaced is not None and replaced.stamp_s == 1.0      # the caller counts it
    assert mail.put_frame(_frame(3.0)).stamp_s == 2.0
    assert mail.pending() == (len(events), 1)
    work = mail.wait(timeout=0.1)
    assert work.events == events and work.frame.stamp_s == 3.0 and not work.nomotion
    assert [ev.kind for ev in work.events] == ['odom', 'compass', None, 'initialpose', None,
                                               None]
    assert mail.pending() == (0, 0)
    with pytest.raises(AttributeError):
        work.events[0].x = 5.0                                  # frozen


def test_full_queue_hands_back_the_dropped_event_and_stop_wakes_the_worker():
    """A full queue drops its oldest event and returns it; stop() ends a blocked wait()."""
    mail = Mailbox(max_events=2)
    mail.push(Odom(1.0, 0, 0, 0))
    mail.push(Odom(2.0, 0, 0, 0))
    dropped = mail.push(Odom(3.0, 0, 0, 0))
    assert dropped == Odom(1.0, 0, 0, 0)
    assert [e.t for e in mail.wait(0.1).events] == [2.0, 3.0]
    idle = mail.wait(timeout=0.05)                  # nothing to do: empty work after timeout
    assert idle.events == [] and idle.frame is None and not idle.nomotion
    got = []
    worker = threading.Thread(target=lambda: got.append(mail.wait(timeout=10.0)))
    worker.start()
    time.sleep(0.1)
    mail.stop()
    worker.join(timeout=2.0)
    assert not worker.is_alive() and got == [None]


def test_nomotion_request_wakes_the_worker_without_a_frame():
    """request_nomotion() alone is work: no frame, nomotion True, then it is cleared."""
    mail = Mailbox()
    mail.request_nomotion()
    work = mail.wait(timeout=1.0)
    assert work.frame is None and work.nomotion and work.events == []
    assert not mail.wait(timeout=0.01).nomotion


def test_health_accounts_for_every_message():
    """Per kind, received = used + superseded + rejected + skipped; in-flight is the rest."""
    h = Health()
    for _ in range(6):
        h.receive('image')
    h.reject('image', 'decode')
    h.supersede('image')
    h.skip('image', 'too_little_motion')
    h.skip('image', 'too_little_motion')
    h.use('image')
    h.use(None)                                   # not a message: ignored
    assert h.in_flight() == {'image': 1}
    h.unskip_and_use('image', 'too_little_motion')   # used later by a nomotion request
    h.use('image')
    assert h.in_flight() == {'image': 0}
    d = h.snapshot()
    assert (d['received.image'], d['used.image'], d['superseded.image']) == (6, 3, 1)
    assert d['rejected.image.decode'] == 1 and d['skipped.image.too_little_motion'] == 1
    assert d['frames_received'] == 6 and d['frames_used'] == 3 and d['frames_superseded'] == 1
    assert d['received_total'] == sum(d[f'{k}_total'] for k in (
        'used', 'superseded', 'rejected', 'skipped')) and d['in_flight_total'] == 0
    h.unskip_and_use('image', 'no_heading')       # nothing skipped for that: no change
    assert h.snapshot()['used.image'] == 3


def test_health_update_statistics_and_diagnostics_message():
    """Filter updates are counted apart from frames; the DiagnosticArray carries the counters."""
    from builtin_interfaces.msg import Time

    from rewag_ros.nodes.diagnostics import values_of
    h = Health()
    h.state = 'active'
    h.updated(0.05, 0.02, None, nomotion=True)
    h.updated(0.07, 0.03, None, nomotion=False)
    d = values_of(h.to_msg(Time(), 'geo'))
    assert d['filter_updates'] == '2' and d['nomotion_updates'] == '1'
    assert float(d['latency_max_s']) == pytest.approx(0.07) and d['frames_used'] == '0'


def test_estimate_carries_the_heading_variance():
    """Estimate.yaw_var is the weighted variance of the headings, wrapped around +-pi."""
    pf = ParticleFilter((0, 0, 100, 100), 20000, motion=MotionModel(0.02, 0.01),
                        resample_threshold=0.1, resampler='systematic', alpha_slow=0.0,
                        alpha_fast=0.0, roughening_m=0.0, converged_spread_m=60.0,
                        init_sampler='random', seed=0)
    rng = np.random.default_rng(1)
    pf.yaw = np.angle(np.exp(1j * rng.normal(np.pi - 0.05, 0.2, pf.n)))   # straddles +-pi
    est = pf.estimate()
    assert est.yaw_var == pytest.approx(0.04, rel=0.05)
    w = rng.random(pf.n)
    pf.log_w = np.log(w / w.sum())
    pf.yaw[:] = 0.3
    pf.yaw[: pf.n // 2] = -0.3
    est = pf.estimate()
    assert est.yaw_var == pytest.approx(0.09, rel=0.05)
