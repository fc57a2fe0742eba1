"""
`TileDatabase.locate`'s per-point loop (tile id and offset from its centre), compiled.

The filter locates every particle in every update. In numpy that is about ten passes over
``(N, 2)`` temporaries (0.5-1.3 ms for 30,000 points on one core); compiled, one pass (about
0.1 ms) with the same floating-point operations, so the ids and offsets are identical.

Compiled by numba on the first call and cached on disk (`rewag_ros.base.jit`).
"""

from __future__ import annotations

import functools

import numpy as np

from rewag_ros.base.jit import compiled


@functools.lru_cache(maxsize=1)
def _compiled():
    return compiled(_locate)


def _locate(xy, x0, y0, s, nx, ny, valid, all_valid, flat, off):
    for p in range(xy.shape[0]):
        fx = np.floor((xy[p, 0] - x0) / s)
        fy = np.floor((xy[p, 1] - y0) / s)
        off[p, 0] = xy[p, 0] - (x0 + (fx + 0.5) * s)
        off[p, 1] = xy[p, 1] - (y0 + (fy + 0.5) * s)
        # the range test on the floats: a NaN or an infinite point is outside, not cast
        if fx >= 0.0 and fx < nx and fy >= 0.0 and fy < ny:
            t = int(fy) * nx + int(fx)
            flat[p] = t if all_valid or valid[t] else -1
        else:
            flat[p] = -1


def locate_points(xy: np.ndarray, origin, tile_size_m: float, nx: int, ny: int,
                  valid: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """
    Points ``(N, 2)`` -> flat tile ids ``(N,)`` int64 (-1 outside or invalid), offsets ``(N, 2)``.

    The offsets are (east, north) metres from the tile centres; ``origin`` is the grid's
    (x0, y0); ``valid: (nx * ny,)`` bool, or None when every tile is valid.
    """
    flat = np.empty(xy.shape[0], np.int64)
    off = np.empty((xy.shape[0], 2), np.float64)
    flags = np.ones(1, np.bool_) if valid is None else np.ascontiguousarray(valid, np.bool_)
    _compiled()(np.ascontiguousarray(xy, np.float64), float(origin[0]), float(origin[1]),
                float(tile_size_m), int(nx), int(ny), flags, valid is None, flat, off)
    return flat, off
