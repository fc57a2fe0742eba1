"""
The per-pose inner loop of `rewag_ros.model.field_table.FieldTable.scores`, compiled.

A pose's score is a sum of ``R`` scalars of the frame's table at fixed offsets from the pose's
own cell (its ray pattern), over its grid norm. In torch that loop is four passes over a
``(P, R)`` array of 4-byte offsets and 2-byte values (about 40 MB of traffic for 30,000
poses); compiled, it reads each pattern row and scalar once and writes one float per pose,
and the scores of 30,000 poses take about 2 ms less on one core (4.4-5.8 against 6.3-8.5 ms).

`gather_scores` is compiled on its first call and cached on disk (`rewag_ros.base.jit`), so
processes that never score a field do not load numba.
"""

from __future__ import annotations

import functools

import numpy as np

from rewag_ros.base.errors import ShapeError
from rewag_ros.base.jit import compiled


@functools.lru_cache(maxsize=1)
def _compiled():
    return compiled(_gather)


def _gather(base, key, pattern, frame, norm, scale, out):
    rays = pattern.shape[1]
    for p in range(base.shape[0]):
        b = base[p]
        row = key[p]
        # four partial sums: the adds of one pose need not wait on each other
        s0 = np.float32(0.0)
        s1 = np.float32(0.0)
        s2 = np.float32(0.0)
        s3 = np.float32(0.0)
        j = 0
        while j + 4 <= rays:
            s0 += frame[b + pattern[row, j]]
            s1 += frame[b + pattern[row, j + 1]]
            s2 += frame[b + pattern[row, j + 2]]
            s3 += frame[b + pattern[row, j + 3]]
            j += 4
        while j < rays:
            s0 += frame[b + pattern[row, j]]
            j += 1
        s = ((s0 + s1) + (s2 + s3)) / max(scale * norm[p], np.float32(1e-9))
        out[p] = min(max(s, np.float32(-1.0)), np.float32(1.0))


@functools.lru_cache(maxsize=1)
def compile_kernel() -> None:
    """Compile (or load from the disk cache) the loop now, so no update waits for it."""
    # numba compiles for the argument types of a call: make one with the types used
    one = np.zeros(1, np.int32)
    gather_scores(one, one, np.zeros((1, 4), np.int32), np.zeros(1, np.float32),
                  np.ones(1, np.float32), 1.0)


def gather_scores(base: np.ndarray, key: np.ndarray, pattern: np.ndarray, frame: np.ndarray,
                  norm: np.ndarray, scale: float) -> np.ndarray:
    """
    Score ``(P,)`` float32: ``sum_j frame[base + pattern[key, j]] / (scale * norm)``, in [-1, 1].

    ``base, key: (P,)`` int32 (a pose's flat offset in ``frame`` and its pattern row);
    ``pattern: (K, R)`` int32 offsets; ``frame: (F,)`` float32; ``norm: (P,)`` float32.
    Every ``base + pattern[key]`` must lie in ``frame``: the caller's window guarantees it
    (the compiled loop does not check).
    """
    if not (base.shape == key.shape == norm.shape and base.ndim == 1 and pattern.ndim == 2
            and frame.ndim == 1):
        raise ShapeError(f'gather_scores: expected base, key, norm (P,), pattern (K, R) and '
                         f'frame (F,), got {base.shape}, {key.shape}, {norm.shape}, '
                         f'{pattern.shape}, {frame.shape}')
    out = np.empty(base.shape, np.float32)
    _compiled()(np.ascontiguousarray(base, np.int32), np.ascontiguousarray(key, np.int32),
                np.ascontiguousarray(pattern, np.int32), np.ascontiguousarray(frame, np.float32),
                np.ascontiguousarray(norm, np.float32), np.float32(scale), out)
    return out
