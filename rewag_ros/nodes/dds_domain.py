"""
Private ROS domain ids for live runs on one machine (tests, the demo, the fuzz benchmark).

Two runs on the same domain see each other's topics. `DomainLease` takes the first domain id
in ``FIRST..LAST`` that no other process holds, by an exclusive ``flock`` on a per-id lock file
in the system's temporary directory; the lock lives as long as the lease (or the process), so
concurrent runs, even of the same test, never share a domain, and a crashed run frees its id.
"""

from __future__ import annotations

import fcntl
import os
import tempfile
from pathlib import Path
from typing import Self

from rewag_ros.base.errors import RewagError

# 0 is every ROS install's default; ids above 101 map to ports that can clash on Linux.
FIRST, LAST = 1, 101


class DomainLease:
    """An exclusive ROS domain id, held until `release` (usable as a context manager)."""

    def __init__(self, lock_dir: str | Path | None = None):
        root = Path(lock_dir or tempfile.gettempdir())
        for domain in range(FIRST, LAST + 1):
            fd = os.open(root / f'rewag_ros_dds_domain_{domain}.lock', os.O_CREAT | os.O_RDWR,
                         0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                continue
            self.domain, self._fd = domain, fd
            return
        raise RewagError(f'all ROS domain ids {FIRST}..{LAST} are held by other runs on this '
                         f'machine (lock files in {root}); wait for them to finish')

    def release(self) -> None:
        """Give the domain id back (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.release()
