"""Spin helpers shared by the node-side tools (demo, fuzz benchmark)."""

from __future__ import annotations

import time
from collections.abc import Callable


def spin_until(executor, predicate: Callable[[], bool], timeout: float,
               period: float = 0.05) -> bool:
    """
    Spin ``executor`` until ``predicate()`` holds or ``timeout`` seconds pass.

    Returns the final value of the predicate, so a caller can tell a timeout from success.
    """
    end = time.monotonic() + timeout
    while time.monotonic() < end and not predicate():
        executor.spin_once(timeout_sec=period)
    return bool(predicate())
