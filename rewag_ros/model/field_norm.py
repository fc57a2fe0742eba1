"""
Norm grid of a field table: the norm of its column sums at every pose of a regular grid.

A `rewag_ros.model.field_table.FieldTable` divides a pose's column sums by their norm, which
depends on the aerial and the pose but not on the camera frame, so it is tabulated once, at
poses every ``norm_step_m`` and ``norm_headings`` headings (``(n, n, bins)``, row 0 = north).

Per pose the norm is ``sqrt(sum_c |sum_r z[cell + offset(r, c), bin(c)]|^2)``: ``R * C``
gathered ``D``-vectors. Done pose by pose that is most of a map's build (about 30 s per km²
on one core). When the grid's poses lie on whole cells with one phase (the defaults: a 4 m
step on 4 m cells), every grid pose of a heading shares one ray pattern, so each column's
sum is a sum of ``R`` shifted, strided slices of one direction bin's plane: the same numbers,
summed in another order (a test holds the two within 1e-5), about twenty times faster. Grid
poses off that lattice (on the aerial's edge, where poses are clamped into the last cell, or
all of them on another grid) are gathered pose by pose.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tqdm import tqdm

_CHUNK = 4096
# bytes of one band's column sums in the sliced norms: bands this small stay in the CPU's cache
# (11 MB bands took 1.6 times as long on a 3 km map, 128-row bands on 1 km twice as long)
_SUMS_BYTES = 3_000_000
_PLANE_BYTES = 128_000_000          # bytes of one band's plane of a direction bin, in float32


@torch.no_grad()
def norm_grid(table, out: torch.Tensor | None = None, progress: bool = False) -> torch.Tensor:
    """
    Norms ``(n, n, norm_headings)`` of ``table`` (a `FieldTable`) at its grid poses.

    ``out``: the tensor to write them into (e.g. a memory map of the field map's file);
    ``progress``: a progress bar per band of grid rows.
    """
    cfg, n = table.cfg, table.norm_side
    ax = ((np.arange(n) - n // 2) * cfg.norm_step_m).astype(np.float32)   # east; north = -ax
    headings = (np.arange(cfg.norm_headings) * 2 * math.pi
                / cfg.norm_headings).astype(np.float32)
    cy, cx, b, a = table._locate_columns(torch.from_numpy(ax), torch.from_numpy(-ax),
                                         torch.zeros(n))[:4]
    hb = table._locate_columns(torch.zeros(len(headings)), torch.zeros(len(headings)),
                               torch.from_numpy(headings))[4]
    step = int(cx[1] - cx[0]) if n > 1 else 0
    # the aligned prefix of each axis: the last grid pose may sit on the aerial's edge,
    # where `_locate_columns` clamps it into the last cell
    my, mx = _aligned(cy, b, step), _aligned(cx, a, step)
    out = torch.empty(n, n, cfg.norm_headings) if out is None else out
    rest = torch.ones(n, n, dtype=torch.bool)
    if my >= 2 and mx >= 2:
        out[:my, :mx] = _by_slices(table, (int(cy[0]), int(cx[0]), int(b[0]), int(a[0])),
                                   step, hb, (my, mx), progress)
        rest[:my, :mx] = False
    i, j = rest.nonzero(as_tuple=True)
    if len(i):
        out[i, j] = _gathered(table, ax[j.numpy()], -ax[i.numpy()], headings)
    return out


def _aligned(cell: torch.Tensor, phase: torch.Tensor, step: int) -> int:
    """Length of the prefix of grid poses on cells ``step`` apart at one phase (0: none)."""
    if step < 1:
        return 0
    ok = (cell - cell[0] == torch.arange(len(cell)) * step) & (phase == phase[0])
    return len(ok) if bool(ok.all()) else int((~ok).nonzero()[0, 0])


def _by_slices(table, first: tuple[int, int, int, int], step: int, hb: torch.Tensor,
               size: tuple[int, int], progress: bool = False) -> torch.Tensor:
    """Norms of the aligned block, by bands of grid rows: per band and bin, float32 once."""
    y0, x0, b0, a0 = first
    (my, mx), bins = size, table.cfg.norm_headings
    sx = (mx - 1) * step + 1
    oy_all = table.off_y[:, b0]
    lo_off, hi_off = int(oy_all.min()), int(oy_all.max())
    rows = table.off_y.shape[2]
    jobs: dict[int, list] = {}        # direction bin -> (heading k, row offsets, column offsets)
    for k in range(bins):
        h = int(hb[k])
        for c in range(table.off_y.shape[3]):
            jobs.setdefault(int(table.bins_k[h, c]), []).append(
                (k, table.off_y[h, b0, :, c].tolist(), table.off_x[h, a0, :, c].tolist()))
    out = torch.empty(my, mx, bins)
    d, span = table.z.shape[-1], hi_off - lo_off
    inner = max(2, _SUMS_BYTES // (4 * mx * d))                  # grid rows summed at a time
    # grid rows whose planes are converted at a time: each plane also holds the rays' reach
    # (`span` rows), so a plane per inner band would convert most rows many times over
    outer = max(1, (_PLANE_BYTES // (4 * table.z.shape[1] * d) - span) // inner) * inner
    s_all = torch.empty(inner, mx, d)                            # one column's sums
    for o0 in tqdm(range(0, my, outer), desc='field norms', unit='band', disable=not progress):
        o1 = min(o0 + outer, my)
        lo = y0 + o0 * step + lo_off
        hi = y0 + (o1 - 1) * step + hi_off + 1
        sq = torch.zeros(bins, o1 - o0, mx)                      # sum over c of |s_c|^2
        for kc, reads in sorted(jobs.items()):
            plane = table.z[lo:hi, :, kc].float()    # (rows, W, D): one band and bin in float32
            for i0 in range(o0, o1, inner):
                i1 = min(i0 + inner, o1)
                sy, top = (i1 - i0 - 1) * step + 1, y0 + i0 * step - lo
                s, acc = s_all[:i1 - i0], sq[:, i0 - o0:i1 - o0]
                for k, oys, oxs in reads:
                    parts = [plane[top + oy:top + oy + sy:step, x0 + ox:x0 + ox + sx:step]
                             for oy, ox in zip(oys, oxs)]
                    if rows == 1:
                        s.copy_(parts[0])
                    else:
                        torch.add(parts[0], parts[1], out=s)
                    for part in parts[2:]:
                        s += part
                    acc[k] += torch.linalg.vecdot(s, s)
        out[o0:o1] = sq.sqrt_().permute(1, 2, 0)
    return out


def _gathered(table, east: np.ndarray, north: np.ndarray,
              headings: np.ndarray) -> torch.Tensor:
    """Norms ``(G, bins)`` of the poses at ``east``, ``north`` ``(G,)``, each heading, gathered."""
    ee = np.repeat(east, len(headings))
    nn = np.repeat(north, len(headings))
    hh = np.tile(headings, len(east))
    poses = torch.from_numpy(np.stack([ee, nn, hh], -1).astype(np.float32))
    out = torch.cat([table._sums(poses[i:i + _CHUNK]).norm(dim=1)
                     for i in range(0, len(poses), _CHUNK)])
    return out.view(len(east), len(headings))
