"""Kidnap bags (`rewag_ros.io.bag_splice`): stamps, odometry and ground truth at the switch."""

import numpy as np
import pytest
import yaml
from rosbags.rosbag2 import Reader
from sim_drive_helpers import write_test_drive

from rewag_ros.base.errors import BagError, RewagError
from rewag_ros.io.bag_reader import SIDECAR_NAME, read_drive
from rewag_ros.io.bag_splice import SpliceError, compose_transform, splice_kidnap
from rewag_ros.io.bag_writer import typestore

SWITCH_S = 12.0


@pytest.fixture(scope='module')
def drives(tmp_path_factory):
    """Two short drives of different routes on the test grid, and their splice."""
    root = tmp_path_factory.mktemp('splice')
    a = write_test_drive(root / 'a', seed=3, length_m=200.0).path
    b = write_test_drive(root / 'b', seed=11, length_m=150.0).path
    info = splice_kidnap(a, b, root / 'kidnap', switch_s=SWITCH_S)
    return a, b, info


def _receive_times(path):
    with Reader(path) as reader:
        return np.array([t for _, t, _ in reader.messages()], dtype=np.int64)


def test_stamps_continue_strictly_after_the_switch(drives):
    a, b, info = drives
    k = read_drive(info.path, load_images=False)
    da, db = read_drive(a, load_images=False), read_drive(b, load_images=False)
    for name in ('odom_t', 'frame_t', 'gt_t', 'compass_t', 'imu_t'):
        t = getattr(k, name)
        assert np.all(np.diff(t) > 0), name
    step = np.median(np.diff(da.odom_t))
    assert k.odom_t[0] == da.odom_t[0]
    last_a = da.odom_t[da.odom_t <= da.t0 + SWITCH_S + 1e-9][-1]
    assert info.last_a_t == pytest.approx(last_a, abs=1e-6)
    assert info.switch_t == pytest.approx(last_a + step, abs=1e-6)
    n_a = int(np.sum(da.odom_t <= da.t0 + SWITCH_S + 1e-9))
    np.testing.assert_allclose(k.odom_t[n_a:], db.odom_t + info.offset_ns * 1e-9, atol=1e-6)
    # the bag receive times move with the header stamps
    times = _receive_times(info.path)
    assert np.all(np.diff(times) >= 0)
    assert times[0] == round(da.t0 * 1e9)
    assert info.switch_ns in set(times.tolist())
    assert times[times < info.switch_ns].max() == round(info.last_a_t * 1e9)


def test_odometry_continues_while_ground_truth_jumps(drives):
    a, b, info = drives
    k = read_drive(info.path, load_images=False)
    da, db = read_drive(a, load_images=False), read_drive(b, load_images=False)
    n_a = int(np.sum(da.odom_t <= da.t0 + SWITCH_S + 1e-9))
    odom_steps = np.hypot(*np.diff(k.odom_pose[:, :2], axis=0).T)
    max_step_a = np.hypot(*np.diff(da.odom_pose[:, :2], axis=0).T).max()
    max_step_b = np.hypot(*np.diff(db.odom_pose[:, :2], axis=0).T).max()
    assert odom_steps[n_a - 1] <= 1e-6           # B's first pose is A's last one
    assert odom_steps.max() <= max(max_step_a, max_step_b) + 1e-6
    yaw_jump = np.angle(np.exp(1j * (k.odom_pose[n_a, 2] - k.odom_pose[n_a - 1, 2])))
    assert abs(yaw_jump) < 1e-6
    # B's odometry moves exactly as before, in the new frame: distances and turns are kept
    steps_b = np.hypot(*np.diff(db.odom_pose[:, :2], axis=0).T)
    np.testing.assert_allclose(odom_steps[n_a:], steps_b, atol=1e-6)
    tx, ty, dyaw = info.odom_transform
    c, s = np.cos(dyaw), np.sin(dyaw)
    moved = db.odom_pose[:, :2] @ np.array([[c, s], [-s, c]]) + [tx, ty]
    np.testing.assert_allclose(k.odom_pose[n_a:, :2], moved, atol=1e-6)
    np.testing.assert_allclose(k.odom_twist[n_a:], db.odom_twist, atol=1e-9)
    # the covariance is rotated with the frame: its eigenvalues are kept
    np.testing.assert_allclose(np.linalg.eigvalsh(k.odom_pose_cov[n_a:, :2, :2]),
                               np.linalg.eigvalsh(db.odom_pose_cov[:, :2, :2]), atol=1e-12)
    # ground truth stays the real position: it jumps by the distance between the places
    jump = np.hypot(*(k.gt_pose[n_a, :2] - k.gt_pose[n_a - 1, :2]))
    true = np.hypot(*(db.gt_pose[0, :2] - da.gt_pose[n_a - 1, :2]))
    assert jump == pytest.approx(true, abs=1e-6)
    assert jump > 10 * max_step_a


def test_message_counts_and_sidecar(drives):
    a, b, info = drives
    with Reader(a) as ra, Reader(b) as rb, Reader(info.path) as rk:
        t_cut = ra.start_time + int(SWITCH_S * 1e9)
        for conn in rk.connections:
            n_a = sum(1 for c, t, _ in ra.messages() if c.topic == conn.topic and t <= t_cut)
            n_b = sum(c.msgcount for c in rb.connections if c.topic == conn.topic)
            assert conn.msgcount == n_a + n_b, conn.topic
            assert info.counts[conn.topic] == (n_a, n_b)
        assert {c.topic: c.msgtype for c in rk.connections} == \
               {c.topic: c.msgtype for c in ra.connections}
    side = yaml.safe_load((info.path / SIDECAR_NAME).read_text())
    assert side['kidnap']['switch_t'] == pytest.approx(info.switch_t)
    assert side['seed'] == 3
    assert not list(info.path.parent.glob('.*partial*'))


def test_frames_of_b_keep_their_pixels(drives):
    _, b, info = drives
    k = read_drive(info.path)
    db = read_drive(b)
    np.testing.assert_array_equal(k.frames[-len(db.frames):], db.frames)
    ts = typestore()
    with Reader(info.path) as r:
        conn = [c for c in r.connections if c.topic == '/camera/camera_info']
        stamps = [(t, ts.deserialize_cdr(raw, c.msgtype).header.stamp)
                  for c, t, raw in r.messages(connections=conn)]
    assert all(t == s.sec * 1_000_000_000 + s.nanosec for t, s in stamps)


def test_switch_by_frames(drives, tmp_path):
    a, b, _ = drives
    da = read_drive(a, load_images=False)
    info = splice_kidnap(a, b, tmp_path / 'k', switch_frames=5)
    k = read_drive(tmp_path / 'k', load_images=False)
    assert info.last_a_t == pytest.approx(da.frame_t[4], abs=1e-6)
    assert np.sum(k.frame_t < info.switch_t - 1e-3) == 5


def test_compose_transform_maps_b_first_onto_a_last():
    a_last, b_first = (10.0, -3.0, 2.5), (-4.0, 7.0, -1.0)
    tx, ty, dyaw = compose_transform(a_last, b_first)
    c, s = np.cos(dyaw), np.sin(dyaw)
    x, y = c * b_first[0] - s * b_first[1] + tx, s * b_first[0] + c * b_first[1] + ty
    assert (x, y) == pytest.approx(a_last[:2])
    assert np.angle(np.exp(1j * (b_first[2] + dyaw - a_last[2]))) == pytest.approx(0, abs=1e-12)


@pytest.mark.parametrize('case', ['switch_beyond_a', 'switch_zero', 'frames_beyond_a',
                                  'topics_differ', 'out_exists', 'both_switches'])
def test_bad_input_is_refused_and_writes_nothing(drives, tmp_path, case):
    a, b, _ = drives
    out = tmp_path / 'out'
    kw = {'switch_s': SWITCH_S}
    other = b
    if case == 'switch_beyond_a':
        kw = {'switch_s': 1e4}
    elif case == 'switch_zero':
        kw = {'switch_s': 0.0}
    elif case == 'frames_beyond_a':
        kw = {'switch_frames': 10_000}
    elif case == 'both_switches':
        kw = {'switch_s': SWITCH_S, 'switch_frames': 3}
    elif case == 'topics_differ':
        other = write_test_drive(tmp_path / 'nogeo', seed=5, length_m=60.0,
                                 style='robot').path
    elif case == 'out_exists':
        out.mkdir()
    with pytest.raises(SpliceError) as exc:
        splice_kidnap(a, other, out, **kw)
    assert isinstance(exc.value, BagError) and isinstance(exc.value, RewagError)
    if case == 'out_exists':
        assert list(out.iterdir()) == []
    else:
        assert not out.exists()
    assert not list(tmp_path.glob('.*partial*'))


def test_cli_kidnap_bag(drives, tmp_path, capsys):
    from rewag_ros.cli.main import main
    a, b, _ = drives
    assert main(['sim', 'kidnap-bag', '--bag', str(a), str(b), '--switch-s', str(SWITCH_S),
                 '--out', str(tmp_path / 'k')]) == 0
    assert 'bag:' in capsys.readouterr().out
    assert (tmp_path / 'k' / 'metadata.yaml').is_file()
    assert main(['sim', 'kidnap-bag', '--bag', str(a), str(b), '--switch-s', '1e4',
                 '--out', str(tmp_path / 'k2')]) != 0
    assert not (tmp_path / 'k2').exists()
