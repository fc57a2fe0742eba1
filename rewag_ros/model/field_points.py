"""
Scores of poses spread over a large field table: each pose's ray points gathered.

`rewag_ros.model.field_table.FieldTable` scores poses through a per-frame product: every
cell of the window the poses reach, times the frame's ground columns, then a few scalar
gathers per pose. Its cost grows with the window, so a cloud spread over a whole city (a
global search) would multiply millions of cells per update. `point_scores` instead gathers
each pose's own ``R * C`` ray-point vectors and sums them per column against the frame:
``R * C * D`` numbers per pose, whatever the area. Same sums, same norm, same clamp as the
window path; the table picks the cheaper one per update (`prefer_points`).
"""

from __future__ import annotations

import contextlib
import math

import torch
import torch.nn.functional as F

# On a 2-core x86 CPU one gathered ray point (a D-vector) costs about twice one window
# product (a cell, bin and column): 52 against 25 ns with 30,000 poses over a 3 km map
# (doc/model.md), so the window is kept while it needs fewer than twice as many products.
WINDOW_SPEEDUP = 2.0
_CHUNK = 256


@contextlib.contextmanager
def window_only():
    """Score by the per-frame window product only inside the block (to time or test it)."""
    global WINDOW_SPEEDUP
    saved, WINDOW_SPEEDUP = WINDOW_SPEEDUP, math.inf
    try:
        yield
    finally:
        WINDOW_SPEEDUP = saved


def prefer_points(window_cells: int, bins: int, columns: int, poses: int, rays: int) -> bool:
    """Whether gathering ``poses * rays`` vectors beats the window's product."""
    return window_cells * bins * columns > WINDOW_SPEEDUP * poses * rays


@torch.no_grad()
def point_scores(table, ground: torch.Tensor, located: tuple, norm: torch.Tensor,
                 scale: float) -> torch.Tensor:
    """
    Scores ``(P,)`` of poses `FieldTable._locate_columns` placed (``located``).

    ``ground: (C, D)`` float32 columns on the table's basis; ``norm: (P,)`` the poses' grid
    norms; ``scale``: the ground descriptor's norm.
    """
    cy, cx, b, a, hb = (t.long() for t in located[:5])
    z = table.z
    _, w, k, d = z.shape
    flat = z.view(-1, d)
    out = torch.empty(len(cy))
    for i in range(0, len(cy), _CHUNK):
        s = slice(i, i + _CHUNK)
        h = hb[s]
        py = cy[s, None, None] + table.off_y[h, b[s]]                  # (p, R, C)
        px = cx[s, None, None] + table.off_x[h, a[s]]
        index = (py * w + px) * k + table.bins_k[h][:, None, :]
        # one bag per pose and column: the gather and the sum over its R rows in one pass
        bags = index.transpose(1, 2).reshape(-1, index.shape[1])        # (p C, R)
        v = F.embedding_bag(bags, flat, mode='sum').float().view(-1, index.shape[2], d)
        out[s] = (v * ground).sum((1, 2))
    return (out / (scale * norm).clamp_min(1e-9)).clamp_(-1.0, 1.0)
