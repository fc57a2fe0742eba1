"""
map -> odom on /tf and the nav2 particle cloud, checked from an independent process.

The geolocalizer runs as its own process and a drive bag is replayed into it by ``bag_player``;
the test's listener sees /tf, ``~/pose`` and ``~/particles`` on the wire only, and reads the
odometry the player sent from the bag.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from rclpy.qos import (
    DurabilityPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from ros_helpers import (
    Listener,
    Proc,
    console,
    diag_values,
    geolocalizer_session,
    make_tiny_assets,
    private_domain,
    start_geolocalizer,
)
from sim_drive_helpers import write_test_drive
from std_srvs.srv import Empty

from rewag_ros.base.frames import quaternion_to_yaw
from rewag_ros.nodes import conversions as cv
from rewag_ros.nodes.transforms import TF_QOS

# Upstream Jazzy type hashes: TFMessage's is what ros2 topic info shows for /tf on a ROS install
# (rosbags' typestore computes it too); ParticleCloud's is rosbags' RIHS01 of Nav2's definitions.
TF_HASH = 'RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087'
CLOUD_HASH = 'RIHS01_193d8cb88ca2b98cd81ece15342744f054bb398ebfa8f6369914432303f42b11'
TOLERANCE_S = 0.25
# every pose the node publishes, kept: ~/pose itself is depth 1
POSE_SUB_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)


@pytest.fixture(scope='module')
def assets(tmp_path_factory):
    """Tiny model + 600 m DB, and a 150 m drive on a street grid inside it."""
    root = tmp_path_factory.mktemp('tf_assets')
    weights, db = make_tiny_assets(root)
    drive = write_test_drive(root / 'drive', seed=4, length_m=150.0)
    return weights, db, drive.path


def _xyyaw(pose) -> tuple[float, float, float]:
    q = pose.orientation
    return pose.position.x, pose.position.y, float(quaternion_to_yaw(q.x, q.y, q.z, q.w))


def _compose(a, b) -> tuple[float, float, float]:
    """2-D ``a * b`` of (x, y, yaw) transforms."""
    c, s = math.cos(a[2]), math.sin(a[2])
    return a[0] + c * b[0] - s * b[1], a[1] + s * b[0] + c * b[1], a[2] + b[2]


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _hash(listener: Listener, topic: str) -> tuple[str, str]:
    """(type, RIHS01 type hash) of the one publisher of ``topic``, once discovered."""
    listener.spin_until(lambda: listener.node.get_publishers_info_by_topic(topic), 10)
    infos = listener.node.get_publishers_info_by_topic(topic)
    assert len(infos) == 1, infos
    return infos[0].topic_type, str(infos[0].topic_type_hash)


@pytest.mark.flaky(reruns=1)
def test_map_to_odom_on_tf_matches_pose_on_every_update(tmp_path, assets):
    """/tf map -> odom composed with odometry is ~/pose (1 mm / 1 mrad) at every update."""
    from nav2_msgs.msg import ParticleCloud
    from rosbags.typesys import Stores, get_typestore
    from tf2_msgs.msg import TFMessage

    from rewag_ros.io.bag_reader import read_drive

    weights, db, bag_dir = assets
    bag = read_drive(bag_dir, load_images=False)
    odom_ns = np.round(bag.odom_t * 1e9).astype(np.int64)
    domain = private_domain()
    lis = Listener(domain)
    node = start_geolocalizer(domain, tmp_path, {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 2000,
        'localizer.update_min_d': 0.0, 'max_published_particles': 300,
        'transform_tolerance': TOLERANCE_S, 'diagnostics_period_s': 0.2})
    player = None
    try:
        lis.subscribe(DiagnosticArray, '/diagnostics')
        lis.subscribe(TFMessage, '/tf', TF_QOS)
        lis.subscribe(PoseWithCovarianceStamped, '/geolocalizer/pose', POSE_SUB_QOS)
        lis.subscribe(ParticleCloud, '/geolocalizer/particles', qos_profile_sensor_data)
        assert lis.spin_until(lambda: diag_values(lis).get('state') == 'active', 30), \
            node.output()
        assert _hash(lis, '/tf') == ('tf2_msgs/msg/TFMessage', TF_HASH)
        assert TF_HASH == get_typestore(Stores.ROS2_JAZZY).hash_rihs01('tf2_msgs/msg/TFMessage')
        assert _hash(lis, '/geolocalizer/particles') == ('nav2_msgs/msg/ParticleCloud',
                                                         CLOUD_HASH)
        player = Proc(console('bag_player') + [str(bag_dir), '--rate', '2', '--wait-for',
                                               '/camera/image_raw', '--wait-for', '/odom'],
                      domain, tmp_path / 'player.log')
        assert lis.spin_until(lambda: player.p.poll() is not None, 90), player.output()
        assert player.p.returncode == 0, player.output()
        lis.spin_for(2.0)   # the last update
        d = diag_values(lis)
    finally:
        if player is not None:
            player.stop()
        code = node.stop()
        lis.close()
    assert code == 0 and 'Traceback' not in node.output(), node.output()
    assert 'not importable' not in node.output(), node.output()

    poses = [m for _, m in lis.got['/geolocalizer/pose']]
    tfs = [t for _, m in lis.got['/tf'] for t in m.transforms]
    assert len(poses) >= 5 and len(poses) == int(d['frames_used']), (len(poses), d)
    assert len(tfs) == len(poses)
    tf_at = {_ns(t.header.stamp): t for t in tfs}
    worst_m = worst_rad = 0.0
    for pose in poses:
        t_ns = _ns(pose.header.stamp)
        tf = tf_at[t_ns + round(TOLERANCE_S * 1e9)]     # post-dated by transform_tolerance
        assert (tf.header.frame_id, tf.child_frame_id) == ('map', 'odom')
        q = tf.transform.rotation
        map_odom = (tf.transform.translation.x, tf.transform.translation.y,
                    float(quaternion_to_yaw(q.x, q.y, q.z, q.w)))
        want = _xyyaw(pose.pose.pose)
        # The node composes with the newest odometry it had applied at the update: one of the
        # odometry messages around the frame's stamp.
        errs = []
        for o in bag.odom_pose[np.abs(odom_ns - t_ns) < 1_000_000_000]:
            got = _compose(map_odom, o)
            errs.append((math.hypot(got[0] - want[0], got[1] - want[1]),
                         abs(math.remainder(got[2] - want[2], 2 * math.pi))))
        dist, dyaw = min(errs)
        assert dist < 1e-3 and dyaw < 1e-3, (cv.stamp_to_sec(pose.header.stamp), dist, dyaw)
        worst_m, worst_rad = max(worst_m, dist), max(worst_rad, dyaw)
    print(f'tf: {len(poses)} updates, worst map->odom * odom->base_link vs ~/pose: '
          f'{worst_m * 1e3:.3f} mm, {worst_rad * 1e3:.3f} mrad')

    clouds = [m for _, m in lis.got['/geolocalizer/particles']]
    assert clouds
    for cloud in clouds:
        w = np.array([p.weight for p in cloud.particles])
        assert len(w) == 300 and np.all(w >= 0) and w.sum() == pytest.approx(1.0, abs=1e-9)
        assert cloud.header.frame_id == 'map'
    assert np.ptp([p.weight for p in clouds[-1].particles]) > 0   # real weights, not 1/N


def test_pose_array_option_and_no_tf(tmp_path):
    """particle_cloud_type pose_array still publishes a PoseArray; tf_broadcast false: no /tf."""
    weights, db = make_tiny_assets(tmp_path)
    params = {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 500,
        'max_published_particles': 50, 'particle_cloud_type': 'pose_array',
        'tf_broadcast': False, 'diagnostics_period_s': 0.2}
    with geolocalizer_session(tmp_path, params) as (_, lis, node):
        lis.subscribe(DiagnosticArray, '/diagnostics')
        lis.subscribe(PoseArray, '/geolocalizer/particles', qos_profile_sensor_data)
        assert lis.spin_until(lambda: diag_values(lis).get('state') == 'active', 30), \
            node.output()
        assert _hash(lis, '/geolocalizer/particles')[0] == 'geometry_msgs/msg/PoseArray'
        assert lis.node.get_publishers_info_by_topic('/tf') == []
        # the cloud of the activation may have gone before discovery: ask for a fresh one
        lis.call(Empty, '/geolocalizer/reinitialize_global_localization')
        assert lis.spin_until(lambda: lis.got['/geolocalizer/particles'], 10), node.output()
    assert len(lis.got['/geolocalizer/particles'][-1][1].poses) == 50


def test_missing_messages_warn_once_and_node_runs(tmp_path, monkeypatch):
    """Without tf2_ros/tf2_msgs/nav2_msgs: one warning, PoseArray particles, no /tf, active."""
    shadow = tmp_path / 'without_messages'
    for pkg in ('tf2_ros', 'tf2_msgs', 'nav2_msgs'):   # an install where these are absent
        (shadow / pkg).mkdir(parents=True)
        (shadow / pkg / '__init__.py').write_text(f'raise ImportError("no {pkg} here")\n')
    monkeypatch.setenv('PYTHONPATH', str(shadow))
    weights, db = make_tiny_assets(tmp_path)
    params = {
        'weights_path': str(weights), 'db_path': str(db), 'localizer.particles': 500,
        'diagnostics_period_s': 0.2}
    with geolocalizer_session(tmp_path, params) as (_, lis, node):
        lis.subscribe(DiagnosticArray, '/diagnostics')
        assert lis.spin_until(lambda: diag_values(lis).get('state') == 'active', 30), \
            node.output()
        assert _hash(lis, '/geolocalizer/particles')[0] == 'geometry_msgs/msg/PoseArray'
        assert lis.node.get_publishers_info_by_topic('/tf') == []
    out = node.output()
    warnings = [ln for ln in out.splitlines() if 'not importable' in ln]
    assert len(warnings) == 1, out
    assert 'tf2_msgs' in warnings[0] and 'nav2_msgs' in warnings[0] and 'make setup' in warnings[0]


def test_post_dating_and_published_weights():
    """Post-dating carries into seconds; weights of the published subset sum to 1 (or uniform)."""
    from builtin_interfaces.msg import Time

    from rewag_ros.nodes.transforms import particle_weights, post_dated

    t = post_dated(Time(sec=10, nanosec=900_000_000), 0.25)
    assert (t.sec, t.nanosec) == (11, 150_000_000)
    lw = np.log(np.array([0.1, 0.2, 0.3, 0.4]))
    np.testing.assert_allclose(particle_weights(lw, np.array([1, 3])), [1 / 3, 2 / 3])
    np.testing.assert_allclose(particle_weights(np.full(4, -np.inf), np.arange(4)), 0.25)
    assert particle_weights(lw, np.zeros(0, np.int64)).shape == (0,)
