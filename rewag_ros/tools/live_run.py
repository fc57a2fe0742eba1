"""
The live-run harness shared by the demo, the fuzz benchmark and the node tests.

A live run puts a ``geolocalizer`` (and usually a ``bag_player``) in child processes on a
private ROS domain (`rewag_ros.nodes.dds_domain.DomainLease`, loopback discovery only) and
listens with an rclpy node of its own `Context` in this process:

- `ros_env`: the child environment (domain, ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``);
- `console`: the command of a console script (``geolocalizer``, ``bag_player``) or its module;
- `Proc`: a child process with its output in a log file, stopped by SIGINT (clean ROS
  shutdown), then killed;
- `write_params` / `start_geolocalizer`: the node with dotted parameter overrides in a
  ``--params-file`` (validated against the declared parameters);
- `Listener`: the in-process rclpy node that records (or calls back on) what arrives, publishes
  and calls services;
- `play_through_node`: a bag played through the node, poses and diagnostics to callbacks (the
  demo and the live kidnap check).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

BIN = Path(sys.executable).parent


def ros_env(domain: int, pythonpath: str | Path | None = None) -> dict[str, str]:
    """Environment for a child process on ``domain``, loopback discovery only."""
    env = dict(os.environ)
    env['ROS_DOMAIN_ID'] = str(domain)
    env['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    env['PYTHONUNBUFFERED'] = '1'
    if pythonpath is not None:
        env['PYTHONPATH'] = os.pathsep.join(
            p for p in (str(pythonpath), env.get('PYTHONPATH', '')) if p)
    return env


def console(name: str) -> list[str]:
    """Command prefix for a console script (``bag_player``, ``geolocalizer``) or its module."""
    exe = BIN / name
    if exe.exists():
        return [str(exe)]
    return [sys.executable, '-m', f'rewag_ros.nodes.{name}']


class Proc:
    """A child process with its output in a log file; ``stop()`` sends SIGINT, then kills."""

    def __init__(self, cmd: list[str], env: dict[str, str], log: Path, cwd: Path | None = None):
        self.cmd, self.log = cmd, Path(log)
        self._fh = open(self.log, 'w')  # noqa: SIM115 - closed in stop()
        self.p = subprocess.Popen(cmd, env=env, stdout=self._fh, stderr=subprocess.STDOUT,
                                  cwd=cwd)

    def output(self) -> str:
        """Everything the process printed so far."""
        if not self._fh.closed:
            self._fh.flush()
        return self.log.read_text()

    def wait(self, timeout: float) -> int:
        """Wait for exit; return the code."""
        return self.p.wait(timeout=timeout)

    def stop(self, timeout: float = 10.0) -> int | None:
        """SIGINT (clean ROS shutdown), then SIGKILL if it does not exit in ``timeout`` s."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGINT)
            try:
                self.p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(timeout=5)
        if not self._fh.closed:
            self._fh.close()
        return self.p.returncode


def write_params(path: Path, overrides: dict, node_name: str = 'geolocalizer') -> Path:
    """Write a ``--params-file`` of the node's defaults with dotted ``overrides``."""
    import yaml

    from rewag_ros.nodes.parameters import (
        geolocalizer_specs,
        localizer_config_class,
        params_yaml_dict,
    )
    specs = geolocalizer_specs(localizer_config_class())
    Path(path).write_text(yaml.safe_dump(params_yaml_dict(specs, overrides, node_name),
                                         sort_keys=False))
    return Path(path)


def start_geolocalizer(domain: int, folder: Path, params: dict, name: str = 'geolocalizer',
                       cwd: Path | None = None, pythonpath: str | Path | None = None) -> Proc:
    """Start the geolocalizer with ``params`` (dotted names); files ``<name>_params.yaml/.log``."""
    folder = Path(folder)
    path = write_params(folder / f'{name}_params.yaml', params)
    return Proc(console('geolocalizer') + ['--ros-args', '--params-file', str(path)],
                ros_env(domain, pythonpath), folder / f'{name}.log', cwd)


class Listener:
    """An rclpy node in its own `Context` on ``domain`` that records what arrives."""

    def __init__(self, domain: int, name: str = 'listener'):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node(name, context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.got: dict[str, list] = {}

    def subscribe(self, msg_type, topic: str, qos=10, on_msg: Callable | None = None):
        """Record every message on ``topic`` in ``got[topic]`` (with receipt time); call back."""
        self.got.setdefault(topic, [])

        def cb(msg, topic=topic):
            self.got[topic].append((time.monotonic(), msg))
            if on_msg is not None:
                on_msg(msg)
        return self.node.create_subscription(msg_type, topic, cb, qos)

    def publisher(self, msg_type, topic: str, qos=10):
        """Create a publisher on this listener's node."""
        return self.node.create_publisher(msg_type, topic, qos)

    def call(self, srv_type, name: str, timeout: float = 10.0, request=None):
        """Call a service (waiting for it to appear); return the response or None."""
        client = self.node.create_client(srv_type, name)
        if not self.spin_until(client.service_is_ready, timeout):
            return None
        future = client.call_async(request if request is not None else srv_type.Request())
        self.spin_until(future.done, timeout)
        return future.result() if future.done() else None

    def spin_once(self, timeout: float = 0.05) -> None:
        """Handle what is pending, waiting up to ``timeout`` s."""
        self.executor.spin_once(timeout_sec=timeout)

    def spin_until(self, predicate, timeout: float) -> bool:
        """Spin until ``predicate()`` is true or ``timeout`` s pass; return the predicate."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return bool(predicate())

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds``."""
        self.spin_until(lambda: False, seconds)

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        import rclpy

        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def latest_diagnostics(listener: Listener, topic: str = '/diagnostics') -> dict[str, str]:
    """Key/values of the newest geolocalizer DiagnosticArray received (empty if none)."""
    from rewag_ros.nodes.diagnostics import values_of
    msgs = listener.got.get(topic, [])
    return values_of(msgs[-1][1]) if msgs else {}


def play_through_node(bag: Path, wait_for: list[str], overrides: dict, out: Path,
                      on_pose: Callable, *, rate: float = 1.0, monitor: str = 'live_monitor',
                      on_diagnostics: Callable | None = None, diagnostics_qos: int = 10,
                      startup_timeout_s: float = 300.0, play_timeout_s: float = 3600.0,
                      settle_s: float = 3.0, settle_timeout_s: float = 30.0,
                      linger_s: float = 0.0, log: Callable[[str], None] = print) -> dict[str, str]:
    """
    Play ``bag`` through a geolocalizer with ``overrides``; return its last diagnostics.

    Both run as child processes on a private domain (`DomainLease`).
    The node starts first; the player (``--wait-for`` each of ``wait_for``) only once the node
    reports ``active``. ``on_pose`` gets every ``~/pose`` message (``on_diagnostics`` every
    ``/diagnostics`` one). After the player exits, the run waits until no pose has come for
    ``settle_s`` (the last frame's update may still be running; at most ``settle_timeout_s``),
    spins ``linger_s`` more and returns the newest diagnostics key/values. Logs go to ``out``.
    """
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseWithCovarianceStamped

    from rewag_ros.base.errors import RewagError
    from rewag_ros.nodes.dds_domain import DomainLease
    from rewag_ros.nodes.geolocalizer import POSE_QOS

    last_pose: list[float] = []

    def pose_cb(msg):
        on_pose(msg)
        last_pose[:] = [time.monotonic()]

    with DomainLease() as lease:
        lis = Listener(lease.domain, monitor)
        lis.subscribe(PoseWithCovarianceStamped, '/geolocalizer/pose', POSE_QOS, pose_cb)
        lis.subscribe(DiagnosticArray, '/diagnostics', diagnostics_qos, on_diagnostics)
        geo = start_geolocalizer(lease.domain, out, overrides)
        player = None
        try:
            log(f'started: {" ".join(geo.cmd)}  (ROS_DOMAIN_ID={lease.domain})')
            lis.spin_until(lambda: geo.p.poll() is not None or latest_diagnostics(lis).get(
                'state') in ('active', 'error'), startup_timeout_s)
            if latest_diagnostics(lis).get('state') != 'active':
                raise RewagError(f'geolocalizer did not become active; see '
                                 f'{out}/geolocalizer.log')
            waits = [a for topic in wait_for for a in ('--wait-for', topic)]
            player = Proc(console('bag_player') + [str(bag), '--rate', str(rate), *waits],
                          ros_env(lease.domain), Path(out) / 'bag_player.log')
            log(f'started: {" ".join(player.cmd)}')
            lis.spin_until(lambda: player.p.poll() is not None, play_timeout_s)
            lis.spin_until(lambda: last_pose and time.monotonic() - last_pose[0] > settle_s,
                           settle_timeout_s)
            lis.spin_for(linger_s)
            return latest_diagnostics(lis)
        finally:
            for proc in (player, geo):
                if proc is not None:
                    proc.stop(timeout=20)
            lis.close()


__all__ = ['Listener', 'Proc', 'console', 'latest_diagnostics', 'play_through_node', 'ros_env',
           'start_geolocalizer', 'write_params']
