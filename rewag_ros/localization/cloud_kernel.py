"""
The filter's per-particle loops over the whole cloud, compiled: motion, resampling, cluster.

Every update moves, resamples and summarises 30,000 particles, and in numpy each is a chain of
passes over ``(N,)`` temporaries: the motion step's rotated displacement, noise and heading
wrap, the systematic resampler's CDF, pointer counts, differences and repeat (about 0.5 ms on
one core), the cluster estimate's cell keys, weight sums and neighbourhood mask. Here each is
one loop (or three) with the same floating-point operations in the same order (numpy's CDF
and per-cell sums are sequential too), so the positions, headings, indices and the chosen cell
are identical, bit for bit. The random draws and the float32 trigonometry stay in numpy, which
vectorises them.

Compiled by numba on the first call and cached on disk (`rewag_ros.base.jit`).
"""

from __future__ import annotations

import functools
import math

import numpy as np

from rewag_ros.base.jit import compiled


@functools.lru_cache(maxsize=1)
def _compiled():
    return compiled(_systematic), compiled(_cluster), compiled(_move)


def _systematic(w, m, u, out):
    # Particle i covers the pointers below_{i-1} .. below_i - 1, so pointer k's ancestor is
    # #{i : below_i <= k}: one histogram of the below_i and a running sum over it, with no
    # branch per copy (copy counts of 0, 1 or 2 would mispredict on every particle).
    n = w.shape[0]
    ends = np.zeros(m + 1, np.int64)
    cdf = 0.0
    for i in range(n):
        cdf += w[i]
        # the last entry is 1 whatever the round-off, so every pointer < 1 finds an index
        c = 1.0 if i == n - 1 else cdf
        ends[int(min(max(math.ceil(c * m - u), 0.0), float(m)))] += 1
    run = 0
    for k in range(m):
        run += ends[k]
        out[k] = run


def _cluster(xy, w, cell, dense_cells, kept):
    n = xy.shape[0]
    for p in range(n):
        if not (np.isfinite(xy[p, 0]) and np.isfinite(xy[p, 1])):
            return False
    fi = np.floor(xy[:, 0] / cell)
    fj = np.floor(xy[:, 1] / cell)
    imin, jmin, jmax = fi.min(), fj.min(), fj.max()
    if jmax - jmin >= dense_cells:        # some particle's key is at least this
        return False
    ny = int(jmax - jmin) + 1
    key = np.empty(n)
    top = 0.0
    for p in range(n):
        key[p] = (fi[p] - imin) * ny + (fj[p] - jmin)
        top = max(top, key[p])
    if top >= dense_cells:                # compared as floats: no overflow on a far particle
        return False
    # the heaviest cell as the sums grow (weights are >= 0, so the last add of the final
    # maximum finds it), the lowest key among equal ones, as an argmax over the final sums
    sums = np.zeros(int(top) + 1)
    best, k = -1.0, 0
    for p in range(n):
        q = int(key[p])
        sums[q] += w[p]
        if sums[q] > best or (sums[q] == best and q < k):
            best, k = sums[q], q
    bi, bj = k // ny, k % ny
    for p in range(n):
        near = abs(fi[p] - imin - bi) <= 1 and abs(fj[p] - jmin - bj) <= 1
        kept[p] = w[p] if near else 0.0
    return True


def compile_kernel() -> None:
    """Compile (or load from the disk cache) the three loops now, so no update waits for it."""
    # numba compiles for the argument types of a call: make one of each with the filter's types
    one, eps = np.ones(1), np.zeros(1, np.float32)
    systematic_indices(one, 1, 0.5)
    cluster_weights(np.zeros((1, 2)), one, 1.0, 4)
    move(np.zeros((1, 2)), eps, eps, np.zeros(2), np.zeros((0, 2), np.float32), 0.0, eps)


def systematic_indices(w: np.ndarray, m: int, u: float) -> np.ndarray:
    """
    Ancestors ``(M,)`` int64 of the pointers ``(u + k) / M`` in the CDF of weights ``w (N,)``.

    ``w`` sums to 1 (non-negative); ``u`` in [0, 1). Particle ``i`` gets
    ``ceil(M cdf_i - u) - ceil(M cdf_{i-1} - u)`` copies, in index order.
    """
    out = np.empty(int(m), np.int64)
    _compiled()[0](np.ascontiguousarray(w, np.float64), int(m), float(u), out)
    return out


def move(xy: np.ndarray, c: np.ndarray, s: np.ndarray, d_map: np.ndarray, noise: np.ndarray,
         heading: float, eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """
    Take the motion model's step: positions ``(N, 2)`` and wrapped headings ``(N,)``.

    ``xy (N, 2)`` float64 moves by ``d_map (2,)`` rotated by each particle's heading error
    ``eps (N,)`` float32 (``c, s``: its cosine and sine), plus ``noise (N, 2)`` float32 (or
    ``(0, 2)``: none); the heading is ``heading + eps`` wrapped to [-pi, pi).
    """
    moved = np.empty_like(xy)
    headings = np.empty(xy.shape[0])
    _compiled()[2](xy, c, s, float(d_map[0]), float(d_map[1]), noise, float(heading), eps,
                   moved, headings)
    return moved, headings


def cluster_weights(xy: np.ndarray, w: np.ndarray, cell_m: float,
                    dense_cells: int) -> np.ndarray | None:
    """
    ``w (N,)`` kept on the heaviest ``cell_m`` cell's 3 x 3 neighbourhood, zero elsewhere.

    ``xy``: ``(N, 2)`` positions (m), N > 0. The cells are keyed over the particles' bounding
    box; None when that needs ``dense_cells`` keys or more (the caller bins sparsely) or a
    position is not finite (the caller's own checks report it).
    """
    kept = np.empty(w.shape[0])
    ok = _compiled()[1](np.ascontiguousarray(xy, np.float64), np.ascontiguousarray(w, np.float64),
                        float(cell_m), int(dense_cells), kept)
    return kept if ok else None


def _move(xy, c, s, d0, d1, noise, heading, eps, moved, headings):
    two_pi = 2.0 * np.pi
    for p in range(xy.shape[0]):
        # float32 c, s and noise widen to float64 as numpy's mixed-type expressions would
        moved[p, 0] = xy[p, 0] + np.float64(c[p]) * d0 - np.float64(s[p]) * d1
        moved[p, 1] = xy[p, 1] + np.float64(s[p]) * d0 + np.float64(c[p]) * d1
        if noise.shape[0]:
            moved[p, 0] += np.float64(noise[p, 0])
            moved[p, 1] += np.float64(noise[p, 1])
        headings[p] = (heading + np.float64(eps[p]) + np.pi) % two_pi - np.pi
