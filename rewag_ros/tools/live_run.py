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
  and calls services.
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


__all__ = ['Listener', 'Proc', 'console', 'latest_diagnostics', 'ros_env', 'start_geolocalizer',
           'write_params']
