"""
Hand-off between the node's subscription callbacks and its filter worker thread.

Callbacks never touch the filter: they validate messages and push typed events here, in O(1). The
worker thread drains the events in arrival order (odometry, heading, camera mounting yaw,
re-initialisations) and takes only the NEWEST camera frame: a frame replaced before the worker got
to it is handed back to the caller (counted as superseded), so a slow update never builds a queue
and latency stays bounded. `OdometryGate` then holds that frame until odometry stamped at or after
it has arrived (or a wall-clock wait ran out), so the motion of an update always reaches its frame,
whichever of the two topics the executor served first. Each event names the input ``kind`` it came
from (the diagnostics counter key), or None for events that are not messages (service calls,
resets).
"""

from __future__ import annotations

import threading
from collections import deque
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from rewag_ros.io.camera_model import CameraModel


@dataclass(frozen=True)
class Frame:
    """A validated camera frame ``rgb (H, W, 3)`` uint8, its camera (None: 90 deg), times."""

    rgb: np.ndarray
    camera: CameraModel | None
    stamp_s: float          # header stamp (s)
    received: float         # time.monotonic() at receipt, for latency


@dataclass(frozen=True)
class Odom:
    """Odometry pose of base_link in the odom frame at ``t`` (s): x, y (m), yaw (rad)."""

    t: float
    x: float
    y: float
    yaw: float
    kind: ClassVar[str] = 'odom'


@dataclass(frozen=True)
class Heading:
    """Absolute ENU yaw (rad) of base_link at ``t`` (s), from the input ``kind``."""

    t: float
    yaw: float
    kind: str


@dataclass(frozen=True)
class CameraYaw:
    """Mounting yaw (rad) of the camera relative to base_link, from the input ``kind``."""

    yaw: float
    kind: str


@dataclass(frozen=True)
class InitialPose:
    """Re-seed around ``mean (3,) = x, y, yaw`` with covariance ``cov (3, 3)`` over x, y, yaw."""

    mean: np.ndarray
    cov: np.ndarray
    kind: ClassVar[str] = 'initialpose'


@dataclass(frozen=True)
class Reinitialize:
    """Global re-localisation (service call)."""

    kind: ClassVar[None] = None


@dataclass(frozen=True)
class ResetBaseline:
    """Forget the previous odometry pose (time jumped back)."""

    kind: ClassVar[None] = None


Event = Odom | Heading | CameraYaw | InitialPose | Reinitialize | ResetBaseline


@dataclass(frozen=True)
class Work:
    """What `Mailbox.wait` hands the worker: events in order, newest frame, nomotion request."""

    events: list
    frame: Frame | None
    nomotion: bool


class Mailbox:
    """Events + newest frame + flags, guarded by one condition variable the worker waits on."""

    def __init__(self, max_events: int = 100_000):
        self._cond = threading.Condition()
        self._events: deque = deque()
        self._max_events = int(max_events)
        self._frame: Frame | None = None
        self._nomotion = False
        self._stop = False

    def push(self, event: Event) -> Event | None:
        """Queue an event; return the oldest one if the queue was full and dropped it."""
        with self._cond:
            dropped = self._events.popleft() if len(self._events) >= self._max_events else None
            self._events.append(event)
            self._cond.notify()
            return dropped

    def put_frame(self, frame: Frame) -> Frame | None:
        """Offer the newest frame; return the frame it replaced (never taken), if any."""
        with self._cond:
            replaced, self._frame = self._frame, frame
            self._cond.notify()
            return replaced

    def request_nomotion(self) -> None:
        """Ask for one update without motion."""
        with self._cond:
            self._nomotion = True
            self._cond.notify()

    def stop(self) -> None:
        """Wake the worker and make `wait` return ``None``."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()

    def pending(self) -> tuple[int, int]:
        """(events queued, frames waiting: 0 or 1)."""
        with self._cond:
            return len(self._events), int(self._frame is not None)

    def wait(self, timeout: float) -> Work | None:
        """Block until there is work (or ``timeout`` s); None once stopped."""
        with self._cond:
            self._cond.wait_for(lambda: self._stop or self._events or self._frame is not None
                                or self._nomotion, timeout=timeout)
            if self._stop:
                return None
            events = list(self._events)
            self._events.clear()
            frame, self._frame = self._frame, None
            nomotion, self._nomotion = self._nomotion, False
            return Work(events, frame, nomotion)


class OdometryGate:
    """
    Holds the newest frame until odometry reaches its stamp, or for at most ``wait_s``.

    The worker feeds it each `Work`; `release` splits the queued events at the held frame's
    stamp: ``before`` (applied ahead of the update, motion up to the frame), the frame (or None
    while it still waits) and ``after`` (applied once the frame was measured).
    """

    def __init__(self, wait_s: float):
        self.wait_s = float(wait_s)
        self._events: list = []
        self._frame: Frame | None = None
        self._since = 0.0                     # receipt of the first frame of this wait
        self._odom_t: float | None = None     # stamp of the newest odometry seen
        self.late = False                     # the released frame waited out wait_s

    def add(self, work: Work) -> Frame | None:
        """Queue ``work``'s events and frame; return the held frame it replaced, if any."""
        for ev in work.events:
            if isinstance(ev, Odom):
                self._odom_t = ev.t
        self._events.extend(work.events)
        replaced = None
        if work.frame is not None:
            replaced, self._frame = self._frame, work.frame
            if replaced is None:    # a newer frame keeps the deadline: frames never starve
                self._since = work.frame.received
        return replaced

    def timeout(self, now: float, idle: float) -> float:
        """How long the worker may block: ``idle``, or less while a frame waits."""
        if self._frame is None:
            return idle
        return min(idle, max(0.0, self._since + self.wait_s - now))

    def release(self, now: float, force: bool = False) -> tuple[list, Frame | None, list]:
        """``(before, frame, after)``; ``force`` (a no-motion request) releases at once."""
        frame = self._frame
        if frame is None:
            events, self._events = self._events, []
            return events, None, []
        cut = next((i for i, ev in enumerate(self._events)
                    if getattr(ev, 't', None) is not None and ev.t > frame.stamp_s),
                   len(self._events))
        before, rest = self._events[:cut], self._events[cut:]
        reached = self._odom_t is not None and self._odom_t >= frame.stamp_s
        waited = now - self._since >= self.wait_s
        if not (reached or waited or force):
            self._events = rest
            return before, None, []
        self._events, self._frame = [], None
        self.late = self.wait_s > 0 and not (reached or force)   # 0: no wait asked for
        return before, frame, rest
