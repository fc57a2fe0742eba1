"""
Geolocalizer health: reject counters, throttled warnings, latency/rate statistics, /diagnostics.

`Health` is plain Python (thread-safe) and is filled by the node's callbacks and worker;
`Health.to_msg` renders one `diagnostic_msgs/DiagnosticStatus` named ``geolocalizer: filter``
whose key/values are documented in ``doc/node.md`` (update rate, latency, ESS, spread,
converged, ``localization`` = ``global_search | tracking | lost`` (`rewag_ros.localization.lock`),
and per input kind ``received.<kind>`` = ``used.<kind>`` + ``superseded.<kind>`` +
``rejected.<kind>.<reason>`` + ``skipped.<kind>.<reason>`` once nothing is in flight).
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue


class Throttle:
    """Allows one event per key every ``period_s`` seconds (monotonic clock)."""

    def __init__(self, period_s: float):
        self.period_s = float(period_s)
        self._last: dict[str, float] = {}

    def ready(self, key: str, now: float | None = None) -> bool:
        """Return True (and remember ``now``) if ``key`` was not allowed in the last period."""
        now = time.monotonic() if now is None else now
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            return False
        self._last[key] = now
        return True


class Health:
    """
    Counters and timing statistics of one geolocalizer (safe to call from any thread).

    Every received message of an input ``kind`` ends in exactly one of: *used* (applied to the
    filter), *superseded* (a newer frame replaced it before the worker took it), *rejected*
    (invalid, with a reason) or *skipped* (valid but not needed, with a reason, e.g. too little
    motion since the last update). ``in_flight.<kind>`` is what is still queued.
    """

    def __init__(self, window: int = 200):
        self._lock = threading.Lock()
        self.received: Counter = Counter()      # kind -> count
        self.used: Counter = Counter()          # kind -> count
        self.superseded: Counter = Counter()    # kind -> count
        self.rejected: Counter = Counter()      # (kind, reason) -> count
        self.skipped: Counter = Counter()       # (kind, reason) -> count
        self.filter_updates = 0
        self.nomotion_updates = 0
        self.time_jumps = 0
        self.frames_odom_late = 0     # measured after odom_wait_s without odometry at the stamp
        self.reinitializations = 0
        self.latency_s: deque = deque(maxlen=window)
        self.update_s: deque = deque(maxlen=window)
        self.update_times: deque = deque(maxlen=window)
        self.estimate = None
        self.mode_checks: int | None = None          # updates with a mode check (None: off)
        self.mode_check_places: int | None = None    # places the last update re-scored
        self.state = 'unconfigured'
        self.message = ''

    def receive(self, kind: str) -> None:
        """Count one received message of ``kind``."""
        with self._lock:
            self.received[kind] += 1

    def use(self, kind: str | None) -> None:
        """Count a message of ``kind`` applied to the filter (None: not a message, ignored)."""
        if kind is not None:
            with self._lock:
                self.used[kind] += 1

    def supersede(self, kind: str = 'image') -> None:
        """Count a frame replaced by a newer one before the worker took it."""
        with self._lock:
            self.superseded[kind] += 1

    def reject(self, kind: str, reason: str) -> int:
        """Count a rejected message; return the running count for (kind, reason)."""
        with self._lock:
            self.rejected[(kind, reason)] += 1
            return self.rejected[(kind, reason)]

    def skip(self, kind: str, reason: str) -> int:
        """Count a valid message that was not needed; return the count for (kind, reason)."""
        with self._lock:
            self.skipped[(kind, reason)] += 1
            return self.skipped[(kind, reason)]

    def unskip_and_use(self, kind: str, reason: str) -> None:
        """Move one message counted skipped for ``reason`` to used (a later request used it)."""
        with self._lock:
            if self.skipped[(kind, reason)] > 0:
                self.skipped[(kind, reason)] -= 1
                self.used[kind] += 1

    def in_flight(self) -> dict[str, int]:
        """Kind -> received messages not (yet) counted in any outcome."""
        with self._lock:
            return self._in_flight()

    def _in_flight(self) -> dict[str, int]:
        out = {}
        for kind, n in self.received.items():
            done = (self.used[kind] + self.superseded[kind]
                    + sum(v for (k, _), v in self.rejected.items() if k == kind)
                    + sum(v for (k, _), v in self.skipped.items() if k == kind))
            out[kind] = n - done
        return out

    def updated(self, latency_s: float, update_s: float, estimate, nomotion: bool,
                checked: int | None = None) -> None:
        """
        Record a finished filter update (image receipt -> pose publish latency).

        ``checked``: the places its mode check re-scored (None: no mode check configured).
        """
        with self._lock:
            if checked is not None:
                self.mode_checks = (self.mode_checks or 0) + int(checked > 0)
                self.mode_check_places = int(checked)
            self.filter_updates += 1
            self.nomotion_updates += int(nomotion)
            self.latency_s.append(float(latency_s))
            self.update_s.append(float(update_s))
            self.update_times.append(time.monotonic())
            self.estimate = estimate

    def rate_hz(self, now: float | None = None, horizon_s: float = 30.0) -> float:
        """Filter updates per second over the last ``horizon_s``."""
        now = time.monotonic() if now is None else now
        with self._lock:
            ts = [t for t in self.update_times if now - t <= horizon_s]
        if len(ts) < 2:
            return 0.0
        return (len(ts) - 1) / max(ts[-1] - ts[0], 1e-9)

    def snapshot(self) -> dict[str, object]:
        """All values as a flat dict (the /diagnostics key/values)."""
        with self._lock:
            lat = np.asarray(self.latency_s, dtype=float)
            upd = np.asarray(self.update_s, dtype=float)
            d: dict[str, object] = {
                'state': self.state,
                'frames_received': self.received['image'],
                'frames_used': self.used['image'],
                'frames_superseded': self.superseded['image'],
                'filter_updates': self.filter_updates,
                'nomotion_updates': self.nomotion_updates,
                'time_jumps': self.time_jumps,
                'frames_odom_late': self.frames_odom_late,
                'reinitializations': self.reinitializations,
                'received_total': int(sum(self.received.values())),
                'used_total': int(sum(self.used.values())),
                'superseded_total': int(sum(self.superseded.values())),
                'rejected_total': int(sum(self.rejected.values())),
                'skipped_total': int(sum(self.skipped.values())),
                'latency_last_s': float(lat[-1]) if lat.size else float('nan'),
                'latency_mean_s': float(lat.mean()) if lat.size else float('nan'),
                'latency_max_s': float(lat.max()) if lat.size else float('nan'),
                'update_median_s': float(np.median(upd)) if upd.size else float('nan'),
            }
            d['in_flight_total'] = int(sum(self._in_flight().values()))
            for name, counter in (('received', self.received), ('used', self.used),
                                  ('superseded', self.superseded)):
                for kind, n in sorted(counter.items()):
                    d[f'{name}.{kind}'] = n
            for name, counter in (('rejected', self.rejected), ('skipped', self.skipped)):
                for (kind, reason), n in sorted(counter.items()):
                    d[f'{name}.{kind}.{reason}'] = n
            est = self.estimate
        if self.mode_checks is not None:
            d.update(mode_checks=self.mode_checks, mode_check_places=self.mode_check_places)
        d['update_rate_hz'] = self.rate_hz()
        if est is not None:
            d.update({'ess': float(est.ess), 'spread_m': float(est.spread_m),
                      'converged': bool(est.converged), 'n_particles': int(est.n_particles),
                      'localization': str(est.state),
                      'x': float(est.mean[0]), 'y': float(est.mean[1])})
        return d

    def to_msg(self, stamp: Time, hardware_id: str, name: str = 'geolocalizer: filter'
               ) -> DiagnosticArray:
        """Render a DiagnosticArray with one status (WARN while not active or not converged)."""
        snap = self.snapshot()
        status = DiagnosticStatus(name=name, hardware_id=hardware_id)
        if snap['state'] == 'error':
            status.level, status.message = DiagnosticStatus.ERROR, self.message or 'error'
        elif snap['state'] != 'active':
            status.level, status.message = DiagnosticStatus.WARN, f"{snap['state']}"
        elif not snap.get('converged', False):
            status.level = DiagnosticStatus.WARN
            status.message = f"active, {snap.get('localization', 'global_search')}, not converged"
        else:
            status.level, status.message = DiagnosticStatus.OK, 'active, converged'
        status.values = [KeyValue(key=k, value=_fmt(v)) for k, v in snap.items()]
        msg = DiagnosticArray()
        msg.header.stamp = stamp
        msg.status = [status]
        return msg


def _fmt(v) -> str:
    if isinstance(v, bool):
        return 'true' if v else 'false'
    if isinstance(v, float):
        return f'{v:.6g}'
    return str(v)


def values_of(msg: DiagnosticArray) -> dict[str, str]:
    """Return key -> value of the first status of a DiagnosticArray (for tests and tools)."""
    return {kv.key: kv.value for kv in msg.status[0].values} if msg.status else {}
