"""
The ReLU head's exact cosine for many poses of one frame (`RewagModel.ground_similarity`).

Per pose the head computes ``z_k = relu(u_k + W1p_k x)`` (K x hid), ``e_k = A_k z_k + c_k``
(K x C) and the cosine of ``e`` with the pose's tile. In torch that is a dozen passes over
``(P, K*hid)`` and ``(P, D)`` temporaries; here, once per call, the hidden units that no pose
of the call can switch on are dropped (`_live_units`: exact; a quarter of the matmul when the
compass holds the headings together), then per cache-sized chunk of poses:

1. ``z`` in one compiled pass (the head's inputs times ``W1p``, ReLU), written where the
   batched matmul reads it;
2. ``e_k = z_k A_k^T`` by ``torch.bmm`` (about three quarters of the arithmetic, at the BLAS's
   rate);
3. ``c``, the dot with the pose's tile row, ``|e|`` and ``|t|`` in one compiled pass.

Same numbers as the materialising head up to float rounding (a test checks 1e-5), in about half
the time of the torch path (`rewag bench filter`, four rounds alternating: the similarity step
of 30,000 converged poses on one core 4.9-7.2 against 11.0-13.4 ms).

Compiled by numba on the first call and cached on disk (`rewag_ros.base.jit`), so
processes that never score a ReLU head do not import numba.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from rewag_ros.base.errors import ShapeError
from rewag_ros.base.jit import compiled

# Above this many tile rows (256 KB of float32 at D = 128) the poses are taken in tile order:
# at 5,510 rows that is about 1 ms less per 30,000 poses; below it the rows stay cached anyway.
_SORT_ROWS = 512


@functools.lru_cache(maxsize=1)
def _compiled():
    return tuple(compiled(f, fastmath=True) for f in (_hidden, _cosine, _tile_order))


def _tile_order(idx, rows, order):
    # a counting sort of the poses by tile row: O(P + U), stable
    start = np.zeros(rows + 1, np.int64)
    for p in range(idx.shape[0]):
        start[idx[p] + 1] += 1
    for r in range(rows):
        start[r + 1] += start[r]
    for p in range(idx.shape[0]):
        order[start[idx[p]]] = p
        start[idx[p]] += 1


def _hidden(x, order, s, n, u, w, z):
    # z[p] = relu(u + x[order[s + p]] @ w): rows of K * hid, which vectorize along the row
    f = x.shape[1]
    m = u.shape[0]
    for p in range(n):
        zr = z[p]
        xr = x[order[s + p]]
        if f == 4:               # the raw pose: one pass over the row, not four
            x0, x1, x2, x3 = xr[0], xr[1], xr[2], xr[3]
            w0, w1, w2, w3 = w[0], w[1], w[2], w[3]
            for j in range(m):
                zr[j] = max(u[j] + x0 * w0[j] + x1 * w1[j] + x2 * w2[j] + x3 * w3[j],
                            np.float32(0.0))
            continue
        for j in range(m):
            zr[j] = u[j]
        for i in range(f):
            xi = xr[i]
            wi = w[i]
            for j in range(m):
                zr[j] += xi * wi[j]
        for j in range(m):
            zr[j] = max(zr[j], np.float32(0.0))


def _cosine(e, cc, order, s, n, idx, tiles, out):
    # e: (chunk, D) = z A^T per pose; out[q] = (e + c) . t / (|e + c| |t|), q = order[s + p].
    # One loop of D per pose: loops as short as C (16) run in numba's scalar remainder.
    d = e.shape[1]
    for p in range(n):
        q = order[s + p]
        t = tiles[idx[q]]
        er = e[p]
        dot = np.float32(0.0)
        nrm = np.float32(0.0)
        tt = np.float32(0.0)
        for j in range(d):
            v = er[j] + cc[j]
            tv = t[j]
            dot += v * tv
            nrm += v * v
            tt += tv * tv          # |t| here, not in a pass over the rows: t is read anyway
        out[q] = dot / (np.sqrt(max(nrm, np.float32(1e-24)))
                        * max(np.sqrt(tt), np.float32(1e-12)))


def _live_units(x: np.ndarray, u: np.ndarray, w1p: np.ndarray, at: np.ndarray):
    """
    Drop the hidden units that no pose of this call can switch on; same numbers, less work.

    A unit's input is affine in the pose's features, so over the box ``[min x, max x]`` that
    holds every pose it is at most ``u + sum_j max(w_j min x_j, w_j max x_j)``. Where that
    bound is clearly negative (a margin far above float32 rounding) the unit's ReLU is 0 for
    every pose: it adds nothing to any embedding. With the compass holding the headings
    together, about a third of the units are such (`rewag bench filter`: each head cut from
    24 units to 18). Each head keeps its live units first and
    is cut to the largest count over the heads (the batched matmul needs one size); the few
    dead units kept to fill a head still give 0. Returns ``u, W1p, A^T`` cut to ``keep``
    units per head, and ``keep``.
    """
    k_heads, hid, _ = at.shape
    f = x.shape[1]
    xt = np.ascontiguousarray(x.T)                 # numpy reduces rows far faster than columns
    lo, hi = xt.min(1)[:, None], xt.max(1)[:, None]                     # (F, 1)
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        return u, w1p, at, hid                     # no box to bound: keep every unit
    bound = u + (np.maximum(w1p, 0) * hi + np.minimum(w1p, 0) * lo).sum(0)    # (K*hid,)
    scale = np.abs(u) + (np.abs(w1p) * np.maximum(np.abs(lo), np.abs(hi))).sum(0)
    live = (bound >= -1e-5 * scale).reshape(k_heads, hid)
    keep = max(int(live.sum(1).max()), 1)
    if keep == hid:
        return u, w1p, at, hid
    sel = np.argsort(~live, axis=1, kind='stable')[:, :keep]               # (K, keep)
    u = np.take_along_axis(u.reshape(k_heads, hid), sel, 1).reshape(-1)
    w1p = np.take_along_axis(w1p.reshape(f, k_heads, hid), sel[None], 2).reshape(f, -1)
    at = np.take_along_axis(at, sel[:, :, None], 1)
    return u, w1p, at, keep


@functools.lru_cache(maxsize=1)
def compile_kernel() -> None:
    """Compile (or load from the disk cache) the loops now, so no update waits for them."""
    # numba compiles for the argument types of a call: make one with the types used
    pre = torch.zeros(2), torch.zeros(4, 2), torch.zeros(1, 2, 1), torch.zeros(1)
    relu_cosine(torch.zeros(2, 4), pre, torch.ones(1, 1), torch.zeros(2, dtype=torch.long), 1)
    _compiled()[2](np.zeros(1, np.int64), 1, np.zeros(1, np.int64))


def relu_cosine(x: torch.Tensor, pre: tuple[torch.Tensor, ...], tiles: torch.Tensor,
                idx: torch.Tensor, chunk: int = 2048) -> torch.Tensor:
    """
    Cosine ``(P,)`` of the ReLU head's embeddings of one frame with the poses' tiles.

    ``x: (P, F)`` the head's inputs (`RewagModel.pose_input`); ``pre`` the frame's terms from
    `PoseSAFA.precompute`: ``u (K*hid,)``, ``W1p (F, K*hid)``, ``A^T (K, hid, C)``,
    ``c (K*C,)``; ``tiles: (U, K*C)`` the tile embeddings (any norm); ``idx: (P,)`` int rows
    of ``tiles``.
    """
    u, w1p, at, cc = pre
    k_heads, hid, c_ch = at.shape
    p, f = x.shape if x.ndim == 2 else (-1, -1)
    if not (u.shape == (k_heads * hid,) and w1p.shape == (f, k_heads * hid)
            and cc.shape == (k_heads * c_ch,) and tiles.ndim == 2
            and tiles.shape[1] == k_heads * c_ch and idx.shape == (p,)):
        raise ShapeError(f'relu_cosine: expected x (P, F), u ({k_heads * hid},), W1p (F, '
                         f'{k_heads * hid}), c ({k_heads * c_ch},), tiles (U, {k_heads * c_ch}) '
                         f'and idx (P,), got {tuple(x.shape)}, {tuple(u.shape)}, '
                         f'{tuple(w1p.shape)}, {tuple(cc.shape)}, {tuple(tiles.shape)}, '
                         f'{tuple(idx.shape)}')
    if p and (int(idx.min()) < 0 or int(idx.max()) >= tiles.shape[0]):
        raise ShapeError(f'relu_cosine: idx out of range of tiles ({tiles.shape[0]} rows)')
    hidden, cosine, tile_order = _compiled()
    out = np.empty(p, np.float32)
    if p == 0:
        return torch.from_numpy(out)
    xn = np.ascontiguousarray(x.detach().numpy(), np.float32)
    un, wn, a, hid = _live_units(xn, u.detach().numpy(), w1p.detach().numpy(),
                                 at.detach().numpy())
    un, wn = np.ascontiguousarray(un), np.ascontiguousarray(wn)
    a = torch.from_numpy(np.ascontiguousarray(a))
    chunk = max(1, min(chunk, p))
    ccn = cc.detach().contiguous().numpy()
    tn = np.ascontiguousarray(tiles.detach().numpy(), np.float32)
    ix = np.ascontiguousarray(idx.numpy(), np.int64)
    order = np.arange(p, dtype=np.int64)
    if tn.shape[0] > _SORT_ROWS:       # poses in tile order: each row is read while cached
        tile_order(ix, tn.shape[0], order)
    z = torch.empty(chunk, k_heads * hid)
    e = torch.empty(chunk, k_heads, c_ch)            # each pose's D numbers in one row
    for s in range(0, p, chunk):
        n = min(chunk, p - s)
        hidden(xn, order, s, n, un, wn, z.numpy())
        # (K, n, hid) @ (K, hid, C) -> (K, n, C), written through a view into (n, K, C)
        torch.bmm(z[:n].view(n, k_heads, hid).transpose(0, 1), a,
                  out=e[:n].transpose(0, 1))
        cosine(e.view(chunk, -1).numpy(), ccn, order, s, n, ix, tn, out)
    return torch.from_numpy(out)
