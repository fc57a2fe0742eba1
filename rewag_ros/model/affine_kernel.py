"""
The per-pose loop of the linear head's exact cosine (`RewagModel._affine_similarity`), compiled.

With the embedding affine in the head's input, ``e(x) = [1, x] EJ``, a pose's cosine with its
tile is ``[1, x] . ab[tile] / sqrt([1, x] G [1, x]^T)`` with ``ab = t EJ^T / |t|`` per tile and
``G = EJ EJ^T`` per frame. In torch that is a gather of a ``(P, 1 + F)`` array, a matmul and
four more passes over ``(P, 1 + F)`` temporaries; compiled, it is F (F + 3) / 2 vectorized
passes over ``(P,)`` columns that stay in cache (about 0.4 ms for 30,000 poses and F = 10 on
one core, against 3-4 ms).

Compiled by numba on the first call and cached on disk as `score_kernel` is (same rules), so
processes that never use a linear head do not import numba.
"""

from __future__ import annotations

import functools

import numpy as np

from rewag_ros.base.errors import ShapeError


@functools.lru_cache(maxsize=1)
def _compiled():
    import numba
    try:
        return numba.njit(cache=True, nogil=True, fastmath=True)(_cosine)
    except RuntimeError:         # no writable cache location: compile in every process
        return numba.njit(nogil=True, fastmath=True)(_cosine)


def _cosine(xt, idx, ab, gram, out):
    f, n = xt.shape
    num = np.empty(n, np.float32)
    quad = np.empty(n, np.float32)
    for p in range(n):
        num[p] = ab[idx[p], 0]
        quad[p] = gram[0, 0]
    # one pass over the poses per input (pair): the inner loops run along P and vectorize
    for j in range(f):
        g0 = np.float32(2.0) * gram[0, j + 1]
        gjj = gram[j + 1, j + 1]
        for p in range(n):
            xj = xt[j, p]
            num[p] += ab[idx[p], j + 1] * xj
            quad[p] += xj * (g0 + gjj * xj)
        for k in range(j + 1, f):        # G is symmetric: the upper triangle, twice
            g = np.float32(2.0) * gram[j + 1, k + 1]
            for p in range(n):
                quad[p] += g * xt[j, p] * xt[k, p]
    for p in range(n):
        out[p] = num[p] / np.sqrt(max(quad[p], np.float32(1e-24)))


@functools.lru_cache(maxsize=1)
def compile_kernel() -> None:
    """Compile (or load from the disk cache) the loop now, so no update waits for it."""
    # numba compiles for the argument types of a call: make one with the types used
    affine_cosine(np.zeros((1, 1), np.float32), np.zeros(1, np.int64),
                  np.ones((1, 2), np.float32), np.eye(2, dtype=np.float32))


def affine_cosine(x: np.ndarray, idx: np.ndarray, ab: np.ndarray,
                  gram: np.ndarray) -> np.ndarray:
    """
    Cosine ``(P,)`` float32 of the poses' affine embeddings with their tiles.

    ``x: (P, F)`` head inputs; ``idx: (P,)`` int rows of ``ab: (U, 1 + F)`` (per tile:
    ``e0 . t / |t|``, ``J t / |t|``); ``gram: (1 + F, 1 + F)`` = ``EJ EJ^T`` (symmetric).
    """
    p, f = x.shape if x.ndim == 2 else (-1, -1)
    if not (x.ndim == 2 and idx.shape == (p,) and ab.ndim == 2 and ab.shape[1] == f + 1
            and gram.shape == (f + 1, f + 1)):
        raise ShapeError(f'affine_cosine: expected x (P, F), idx (P,), ab (U, F + 1) and gram '
                         f'(F + 1, F + 1), got {x.shape}, {idx.shape}, {ab.shape}, '
                         f'{gram.shape}')
    if p and (int(idx.min()) < 0 or int(idx.max()) >= ab.shape[0]):
        raise ShapeError(f'affine_cosine: idx out of range of ab ({ab.shape[0]} rows)')
    out = np.empty(p, np.float32)
    # (F, P): the kernel runs along the poses
    _compiled()(np.ascontiguousarray(x.T, np.float32), np.ascontiguousarray(idx, np.int64),
                np.ascontiguousarray(ab, np.float32), np.ascontiguousarray(gram, np.float32),
                out)
    return out
