"""bag_player: a rosbags-written bag played by a separate process into a live rclpy subscriber."""

from __future__ import annotations

import time

import numpy as np
import pytest
from nav_msgs.msg import Odometry
from ros_helpers import Listener, Proc, console, private_domain, write_tiny_bag
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import Image
from std_msgs.msg import Float64

from rewag_ros.base.errors import BagError, ConfigError
from rewag_ros.nodes.bag_player import PlayerConfig, message_class, parse_remaps
from rewag_ros.nodes.conversions import image_from_msg, odometry_from_msg, stamp_to_sec


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_bag_player_plays_into_live_subscriber(tmp_path, request, storage):
    """All installed topics arrive in order with their content; remap, /clock and rate work."""
    domain = private_domain()
    bag = write_tiny_bag(tmp_path / 'bag', storage=storage, n=20, hz=10.0)
    lis = Listener(domain)
    try:
        lis.subscribe(Image, '/cam', qos=50)
        lis.subscribe(Odometry, '/odom', qos=50)
        lis.subscribe(Float64, '/compass/bearing_deg', qos=50)
        lis.subscribe(Clock, '/clock', qos=50)
        # 2 s of bag at rate 2 -> ~1 s of playback
        player = Proc(console('bag_player') + [str(bag), '--rate', '2', '--remap',
                                               '/camera/image_raw:=/cam', '--wait-for', '/cam',
                                               '--wait-for', '/odom', '--linger', '0.5'],
                      domain, tmp_path / 'player.log')
        done = lis.spin_until(lambda: len(lis.got['/cam']) >= 20 and
                              len(lis.got['/odom']) >= 20 and
                              len(lis.got['/compass/bearing_deg']) >= 20, timeout=30)
        code = player.wait(timeout=30)
        out = player.output()
        assert done, out
        assert code == 0, out
        assert 'skipping /thing' in out and 'not installed' in out, out

        imgs = [m for _, m in lis.got['/cam']]
        for i, m in enumerate(imgs):
            rgb = image_from_msg(m)
            assert rgb.shape == (4, 6, 3)
            assert tuple(rgb[0, 0]) == (i % 256, (2 * i) % 256, (3 * i) % 256)
            assert stamp_to_sec(m.header.stamp) == pytest.approx(i / 10.0)
        xs = [odometry_from_msg(m)[1] for _, m in lis.got['/odom']]
        assert xs == [float(i) for i in range(20)]
        bearings = [m.data for _, m in lis.got['/compass/bearing_deg']]
        assert bearings == [10.0 * i for i in range(20)]

        # scaled rate: 1.9 s of bag time at rate 2 -> ~0.95 s between first and last image
        t_img = np.array([t for t, _ in lis.got['/cam']])
        span = t_img[-1] - t_img[0]
        assert 0.7 < span < 1.6, span
        clock = [stamp_to_sec(m.clock) for _, m in lis.got['/clock']]
        assert len(clock) >= 5
        assert np.all(np.diff(clock) >= 0) and 0.0 <= clock[0] and clock[-1] <= 1.95
    finally:
        lis.close()


def test_bag_player_start_offset_and_loop(tmp_path, request):
    """--start-offset skips the start; --loop replays (bag time jumps back to the offset)."""
    domain = private_domain()
    bag = write_tiny_bag(tmp_path / 'bag', n=10, hz=10.0)
    lis = Listener(domain)
    try:
        lis.subscribe(Odometry, '/odom', qos=50)
        player = Proc(console('bag_player') + [str(bag), '--rate', '4', '--start-offset', '0.5',
                                               '--loop', '--max-loops', '2', '--no-clock',
                                               '--wait-for', '/odom', '--linger', '0.5'],
                      domain, tmp_path / 'player.log')
        lis.spin_until(lambda: len(lis.got['/odom']) >= 10, timeout=30)
        code = player.wait(timeout=30)
        assert code == 0, player.output()
        xs = [odometry_from_msg(m)[1] for _, m in lis.got['/odom']]
        assert xs == [5.0, 6.0, 7.0, 8.0, 9.0] * 2
    finally:
        lis.close()


def test_bag_player_errors_are_clear(tmp_path, request):
    """Bad options and a missing bag fail with an exit code and a message, not a traceback."""
    with pytest.raises(ConfigError, match='FROM:=TO'):
        parse_remaps(['/a=/b'])
    with pytest.raises(ConfigError, match='rate'):
        PlayerConfig(rate=0.0)
    with pytest.raises(BagError, match='not installed'):
        message_class('not_installed_pkg/msg/Thing')
    assert message_class('sensor_msgs/msg/Image') is Image
    domain = private_domain()
    t0 = time.monotonic()
    p = Proc(console('bag_player') + [str(tmp_path / 'missing')], domain, tmp_path / 'p.log')
    assert p.wait(timeout=30) == 1
    assert 'does not exist' in p.output()
    assert time.monotonic() - t0 < 30
