"""
``bag_player``: play a rosbag2 (mcap or sqlite3) into live ROS 2 topics (``ros2 bag play``).

The bag is read with `rosbags` (pure Python); every message is published as its raw CDR bytes
(exactly what rosbag2 stores) on a publisher of the installed rclpy message class, found by
importing ``pkg.msg`` for the bag's type name ``pkg/msg/Type``. Topics whose type is not installed,
or whose first message the installed type cannot deserialize, are skipped with a warning.

Features: real or scaled rate (``--rate``), ``/clock`` (rosgraph_msgs/Clock, bag time, at
``--clock-hz``), ``--loop``, ``--start-offset`` (seconds after the bag start), topic remapping
``--remap /a:=/b``, topic selection ``--topics``, waiting until chosen topics have a subscriber
(``--wait-for /topic``). ``/tf_static`` is published transient-local (latched), as tf2's static
broadcaster does, so a node that subscribes later still gets it. Run ``bag_player --help``.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock

from rewag_ros.base.config import from_dict
from rewag_ros.base.errors import BagError, ConfigError, RewagError
from rewag_ros.nodes.conversions import sec_to_stamp

STATIC_QOS = QoSProfile(depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL)

HELP = 'play a rosbag2 (mcap/sqlite3) into live topics, publishing /clock (ros2 bag play stand-in)'


@dataclass(frozen=True)
class PlayerConfig:
    """How to play a bag."""

    rate: float = 1.0                 # playback speed factor (> 0)
    loop: bool = False                # start over at the end (bag time jumps back)
    start_offset_s: float = 0.0       # skip this many seconds from the bag start
    remap: tuple[str, ...] = ()       # 'from:=to' topic remappings
    topics: tuple[str, ...] = ()      # only these bag topics (empty: all)
    clock: bool = True                # publish /clock with the bag time
    clock_hz: float = 20.0            # /clock publish rate (wall clock)
    wait_for: tuple[str, ...] = ()    # wait until these (output) topics have a subscriber
    wait_timeout_s: float = 30.0      # give up waiting after this long (then play anyway)
    queue_depth: int = 100            # publisher history depth (reliable, volatile)
    linger_s: float = 1.0             # keep publishers alive this long after the end
    max_loops: int = 0                # with loop: stop after this many passes (0: forever)

    def __post_init__(self):
        """Reject impossible values."""
        if not self.rate > 0:
            raise ConfigError(f'rate must be > 0, got {self.rate}')
        if self.start_offset_s < 0:
            raise ConfigError(f'start_offset_s must be >= 0, got {self.start_offset_s}')
        if not self.clock_hz > 0:
            raise ConfigError(f'clock_hz must be > 0, got {self.clock_hz}')
        if self.queue_depth < 1:
            raise ConfigError(f'queue_depth must be >= 1, got {self.queue_depth}')
        parse_remaps(self.remap)


def parse_remaps(rules) -> dict[str, str]:
    """['/a:=/b', ...] -> {'/a': '/b'}; raises `ConfigError` on a malformed rule."""
    out = {}
    for rule in rules:
        src, sep, dst = str(rule).partition(':=')
        if not sep or not src or not dst:
            raise ConfigError(f'bad remap {rule!r}; expected FROM:=TO, e.g. /odom:=/wheel/odom')
        out[_abs(src)] = _abs(dst)
    return out


def _abs(topic: str) -> str:
    return topic if topic.startswith('/') else '/' + topic


def message_class(msgtype: str):
    """Map a rosbags type name 'pkg/msg/Type' (or 'pkg/Type') to the installed rclpy class."""
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or not all(parts):
        raise BagError(f'cannot parse message type {msgtype!r}')
    pkg, kind, name = parts
    try:
        module = importlib.import_module(f'{pkg}.{kind}')
        return getattr(module, name)
    except (ImportError, AttributeError) as exc:
        raise BagError(f'message type {msgtype} is not installed ({exc})') from None


@dataclass
class PlayStats:
    """What a playback did."""

    published: Counter = dataclasses.field(default_factory=Counter)
    skipped_topics: dict = dataclasses.field(default_factory=dict)
    loops: int = 0
    wall_s: float = 0.0


class BagPlayer:
    """Publishes a bag's messages on ``node`` at the bag's (scaled) timing."""

    def __init__(self, node: Node, bag: Path, cfg: PlayerConfig):
        self.node, self.bag, self.cfg = node, Path(bag), cfg
        if not self.bag.exists():
            raise BagError(f'bag {self.bag} does not exist')
        self.remap = parse_remaps(cfg.remap)
        self.stats = PlayStats()
        self._pubs: dict[int, object] = {}   # connection id -> publisher
        self._out_topic: dict[int, str] = {}
        self._clock_pub = node.create_publisher(Clock, '/clock', 10) if cfg.clock else None
        self._last_clock_ns = None

    def _setup(self, reader: Reader) -> list:
        """Create a publisher for each playable connection; return those connections."""
        qos = QoSProfile(depth=self.cfg.queue_depth)
        wanted = {_abs(t) for t in self.cfg.topics}
        by_topic: dict[str, object] = {}
        conns = []
        for conn in reader.connections:
            if wanted and conn.topic not in wanted:
                continue
            fmt = getattr(conn.ext, 'serialization_format', 'cdr')
            if fmt != 'cdr':
                self._skip(conn.topic, f'serialization {fmt!r} is not cdr')
                continue
            try:
                cls = message_class(conn.msgtype)
            except BagError as exc:
                self._skip(conn.topic, str(exc))
                continue
            if not self._check_first(reader, conn, cls):
                continue
            out = self.remap.get(conn.topic, conn.topic)
            key = (out, conn.msgtype)
            if key not in by_topic:   # static transforms are latched, as tf2 publishes them
                by_topic[key] = self.node.create_publisher(
                    cls, out, STATIC_QOS if out == '/tf_static' else qos)
            self._pubs[conn.id] = by_topic[key]
            self._out_topic[conn.id] = out
            conns.append(conn)
        missing = wanted - {c.topic for c in conns} - set(self.stats.skipped_topics)
        for topic in sorted(missing):
            self._skip(topic, 'not in the bag')
        if not conns:
            raise BagError(f'{self.bag}: no playable topics '
                           f'(skipped: {self.stats.skipped_topics})')
        return conns

    def _skip(self, topic: str, why: str) -> None:
        self.stats.skipped_topics[topic] = why
        self.node.get_logger().warning(f'skipping {topic}: {why}')

    def _check_first(self, reader: Reader, conn, cls) -> bool:
        for _, _, raw in reader.messages(connections=[conn]):
            try:
                deserialize_message(bytes(raw), cls)
            except Exception as exc:  # noqa: BLE001 - any failure means "cannot play this"
                self._skip(conn.topic, f'installed {conn.msgtype} cannot read it: {exc}')
                return False
            return True
        return True  # empty topic: nothing to check

    def _publish_clock(self, t_ns: int) -> None:
        if self._clock_pub is None:
            return
        msg = Clock()
        msg.clock = sec_to_stamp(t_ns * 1e-9)
        self._clock_pub.publish(msg)
        self._last_clock_ns = t_ns

    def wait_for_subscribers(self) -> bool:
        """Block until every ``wait_for`` topic has a subscriber (or the timeout passes)."""
        if not self.cfg.wait_for:
            return True
        deadline = time.monotonic() + self.cfg.wait_timeout_s
        topics = [_abs(t) for t in self.cfg.wait_for]
        while rclpy.ok() and time.monotonic() < deadline:
            if all(self.node.count_subscribers(t) > 0 for t in topics):
                return True
            time.sleep(0.05)
        self.node.get_logger().warning(f'no subscriber on {topics} after '
                                       f'{self.cfg.wait_timeout_s:.0f} s; playing anyway')
        return False

    def play(self) -> PlayStats:
        """Play (and loop) the bag; return the statistics."""
        t_start = time.monotonic()
        with Reader(self.bag) as reader:
            conns = self._setup(reader)
            self.wait_for_subscribers()
            t0_ns = reader.start_time + round(self.cfg.start_offset_s * 1e9)
            if t0_ns > reader.end_time:
                raise BagError(f'start offset {self.cfg.start_offset_s} s is past the bag end '
                               f'({(reader.end_time - reader.start_time) * 1e-9:.1f} s)')
            while rclpy.ok():
                self._play_once(reader, conns, t0_ns)
                self.stats.loops += 1
                if not self.cfg.loop or (self.cfg.max_loops and
                                         self.stats.loops >= self.cfg.max_loops):
                    break
        self.stats.wall_s = time.monotonic() - t_start
        return self.stats

    def _play_once(self, reader: Reader, conns: list, t0_ns: int) -> None:
        rate, period = self.cfg.rate, 1.0 / self.cfg.clock_hz
        wall0 = time.monotonic()
        self._publish_clock(t0_ns)
        next_clock = wall0 + period
        for conn, t_ns, raw in reader.messages(connections=conns, start=t0_ns):
            target = wall0 + (t_ns - t0_ns) * 1e-9 / rate
            while True:
                now = time.monotonic()
                if not rclpy.ok():
                    return
                if self._clock_pub is not None and now >= next_clock:
                    self._publish_clock(t0_ns + int((now - wall0) * rate * 1e9))
                    next_clock = max(next_clock + period, now)
                if now >= target:
                    break
                wake = min(target, next_clock) if self._clock_pub is not None else target
                time.sleep(max(0.0, min(wake - now, 0.1)))
            self._pubs[conn.id].publish(bytes(raw))
            self.stats.published[self._out_topic[conn.id]] += 1


def play(cfg: PlayerConfig, bag: Path, node: Node | None = None) -> PlayStats:
    """Play ``bag`` with ``cfg`` on ``node`` (or a fresh node named ``bag_player``)."""
    own = node is None
    node = node or rclpy.create_node('bag_player')
    try:
        stats = BagPlayer(node, bag, cfg).play()
        time.sleep(cfg.linger_s)
        return stats
    finally:
        if own:
            node.destroy_node()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Command-line options of ``bag_player``."""
    parser.add_argument('bag', type=Path, help='rosbag2 directory (mcap or sqlite3)')
    parser.add_argument('--rate', type=float, default=1.0, help='playback speed factor')
    parser.add_argument('--loop', action='store_true', help='play again from the start')
    parser.add_argument('--max-loops', type=int, default=0, help='with --loop: stop after N')
    parser.add_argument('--start-offset', type=float, default=0.0, metavar='SEC',
                        help='start this many seconds into the bag')
    parser.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                        help='rename a topic (repeatable), e.g. /odom:=/wheel/odom')
    parser.add_argument('--topics', nargs='+', default=[], help='play only these bag topics')
    parser.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    parser.add_argument('--clock-hz', type=float, default=20.0, help='/clock rate (Hz)')
    parser.add_argument('--wait-for', action='append', default=[], metavar='TOPIC',
                        help='wait until TOPIC (after remapping) has a subscriber (repeatable)')
    parser.add_argument('--wait-timeout', type=float, default=30.0, metavar='SEC')
    parser.add_argument('--linger', type=float, default=1.0, metavar='SEC',
                        help='keep the publishers alive this long after the last message')


def config_from_args(ns: argparse.Namespace) -> PlayerConfig:
    """Turn the argparse namespace into a validated `PlayerConfig`."""
    return from_dict(PlayerConfig, {
        'rate': ns.rate, 'loop': ns.loop, 'max_loops': ns.max_loops,
        'start_offset_s': ns.start_offset, 'remap': list(ns.remap), 'topics': list(ns.topics),
        'clock': not ns.no_clock, 'clock_hz': ns.clock_hz, 'wait_for': list(ns.wait_for),
        'wait_timeout_s': ns.wait_timeout, 'linger_s': ns.linger})


def run(ns: argparse.Namespace) -> int:
    """Play the bag named in ``ns`` (rclpy must be initialised); return an exit code."""
    cfg = config_from_args(ns)
    stats = play(cfg, ns.bag)
    total = sum(stats.published.values())
    print(f'bag_player: published {total} messages in {stats.wall_s:.1f} s '
          f'({stats.loops} pass(es)): {dict(stats.published)}', flush=True)
    return 0


def split_ros_args(argv: list[str]) -> tuple[list[str], list[str]]:
    """
    Split argv into (our arguments, ``--ros-args ... [--]`` sections for rclpy).

    rcl would otherwise treat our ``--remap a:=b`` values as (deprecated) global remap rules.
    """
    ours, ros, inside = [], [], False
    for a in argv:
        if a == '--ros-args':
            inside = True
            ros.append(a)
        elif inside and a == '--':
            inside = False
            ros.append(a)
        else:
            (ros if inside else ours).append(a)
    return ours, ros


def main(args: list[str] | None = None) -> int:
    """Console entry point: ``bag_player BAG [--rate R] [--loop] ... [--ros-args ...]``."""
    args = list(sys.argv if args is None else args)  # like sys.argv: program name first
    argv, ros_args = split_ros_args(args[1:])
    rclpy.init(args=args[:1] + ros_args)
    parser = argparse.ArgumentParser(prog='bag_player', description=HELP)
    add_arguments(parser)
    ns = parser.parse_args(argv)
    code = 0
    try:
        code = run(ns)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RewagError as exc:
        print(f'bag_player: error: {exc}', file=sys.stderr)
        code = 1
    finally:
        rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    sys.exit(main())
