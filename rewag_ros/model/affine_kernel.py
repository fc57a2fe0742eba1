"""
The per-pose loop of the linear head's exact cosine (`RewagModel._affine_similarity`), compiled.

With the embedding affine in the head's input ``x`` (the masked pose's features,
`rewag_ros.model.siamese.pose_features`), ``e(x) = [1, x] EJ``, a pose's cosine with its tile
is ``[1, x] . ab[tile] / sqrt([1, x] G [1, x]^T)`` with ``ab = t EJ^T / |t|`` per tile and
``G = EJ EJ^T`` per frame. In torch that is the features, a gather of a ``(P, 1 + F)`` array,
a matmul and four more passes over ``(P, 1 + F)`` temporaries; compiled, it is the F feature
columns and F (F + 3) / 2 vectorized passes over ``(P,)`` columns that stay in cache (about
0.6 ms for 30,000 poses and F = 10 on one core, against 3-5 ms).

Compiled by numba on the first call and cached on disk (`rewag_ros.base.jit`), so
processes that never use a linear head do not import numba.
"""

from __future__ import annotations

import functools

import numpy as np

from rewag_ros.base.errors import ShapeError
from rewag_ros.base.jit import compiled
from rewag_ros.model.config import POSE_FEATURES


@functools.lru_cache(maxsize=1)
def _compiled():
    return compiled(_cosine, fastmath=True)


def _cosine(pt, mask, f, idx, ab, gram, out):
    n = pt.shape[1]
    xt = np.empty((f, n), np.float32)
    # the head's inputs, as `pose_features` makes them from the masked pose (F = 4, 10 or 18)
    for p in range(n):
        dx = pt[0, p] * mask[0]
        dy = pt[1, p] * mask[1]
        c = pt[2, p] * mask[2]
        s = pt[3, p] * mask[3]
        xt[0, p] = dx
        xt[1, p] = dy
        xt[2, p] = c
        xt[3, p] = s
        if f > 4:
            c2 = c * c - s * s
            s2 = np.float32(2.0) * c * s
            xt[4, p] = dx * c
            xt[5, p] = dx * s
            xt[6, p] = dy * c
            xt[7, p] = dy * s
            xt[8, p] = c2
            xt[9, p] = s2
            if f > 10:
                c3 = c2 * c - s2 * s
                s3 = s2 * c + c2 * s
                xt[10, p] = c3
                xt[11, p] = s3
                xt[12, p] = c3 * c - s3 * s
                xt[13, p] = s3 * c + c3 * s
                xt[14, p] = dx * c2
                xt[15, p] = dx * s2
                xt[16, p] = dy * c2
                xt[17, p] = dy * s2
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
    affine_cosine(np.zeros((1, 4), np.float32), np.ones(4, np.float32), 'raw',
                  np.zeros(1, np.int64), np.ones((1, 5), np.float32), np.eye(5, dtype=np.float32))


def affine_cosine(poses: np.ndarray, mask: np.ndarray, features: str, idx: np.ndarray,
                  ab: np.ndarray, gram: np.ndarray) -> np.ndarray:
    """
    Cosine ``(P,)`` float32 of the poses' affine embeddings with their tiles.

    ``poses: (P, 4)`` (dx, dy, cos, sin), ``mask: (4,)`` the variant's pose mask, ``features``
    a `POSE_FEATURES` kind (F inputs); ``idx: (P,)`` int rows of ``ab: (U, 1 + F)`` (per tile:
    ``e0 . t / |t|``, ``J t / |t|``); ``gram: (1 + F, 1 + F)`` = ``EJ EJ^T`` (symmetric).
    """
    if features not in POSE_FEATURES:
        raise ShapeError(f'affine_cosine: pose features {features!r} unknown; valid: '
                         f'{sorted(POSE_FEATURES)}')
    f = POSE_FEATURES[features]
    p = poses.shape[0] if poses.ndim == 2 else -1
    if not (poses.shape == (p, 4) and mask.shape == (4,) and idx.shape == (p,)
            and ab.ndim == 2 and ab.shape[1] == f + 1 and gram.shape == (f + 1, f + 1)):
        raise ShapeError(f'affine_cosine: expected poses (P, 4), mask (4,), idx (P,), ab (U, '
                         f'{f + 1}) and gram ({f + 1}, {f + 1}) for {features!r} features, got '
                         f'{poses.shape}, {mask.shape}, {idx.shape}, {ab.shape}, {gram.shape}')
    if p and (int(idx.min()) < 0 or int(idx.max()) >= ab.shape[0]):
        raise ShapeError(f'affine_cosine: idx out of range of ab ({ab.shape[0]} rows)')
    out = np.empty(p, np.float32)
    # (4, P): the kernel runs along the poses
    _compiled()(np.ascontiguousarray(poses.T, np.float32), np.ascontiguousarray(mask, np.float32),
                f, np.ascontiguousarray(idx, np.int64),
                np.ascontiguousarray(ab, np.float32), np.ascontiguousarray(gram, np.float32),
                out)
    return out
