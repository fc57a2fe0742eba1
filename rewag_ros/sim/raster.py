"""
On-demand chunk rasters of a 2.5D world and the LRU pool that serves renderers from them.

The world plane is cut into square chunks of ``chunk_px`` pixels at ``mpp`` metres per pixel,
chunk ``(cx, cy)`` covering ``x in [cx*C, (cx+1)*C)``, ``y in [cy*C, (cy+1)*C)`` with
``C = chunk_px * mpp``. Chunk arrays are indexed ``[row, col]`` with the row growing *north*
(``row = floor((y - y0) / mpp)``). A world source computes any chunk on its own (a pure function
of the world's seed/config), so nothing city-sized is ever held in memory.

Layers per pixel: ``height`` (m above ground, float32), ``mat`` (material id, uint8), ``top``
(albedo seen from above, RGB uint8) and ``side`` (albedo of the vertical faces, RGB uint8).
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rewag_ros.base.errors import ShapeError, SimError


@dataclass
class Layers:
    """Raster layers of a square window: ``height, mat (n, n)``, ``top, side (n, n, 3)``."""

    height: np.ndarray
    mat: np.ndarray
    top: np.ndarray
    side: np.ndarray

    @classmethod
    def empty(cls, n: int) -> Layers:
        """Zero-initialised layers of ``n`` x ``n`` pixels."""
        return cls(np.zeros((n, n), np.float32), np.zeros((n, n), np.uint8),
                   np.zeros((n, n, 3), np.uint8), np.zeros((n, n, 3), np.uint8))


class ChunkSource(Protocol):
    """Anything that can rasterise a square window of the world (procedural city, OSM city)."""

    def rasterize(self, x0: float, y0: float, n: int, mpp: float) -> Layers:
        """Layers of the ``n`` x ``n`` px window with south-west corner ``(x0, y0)``."""


@dataclass(frozen=True)
class Lookup:
    """Chunk-slot table covering a box of chunks of one level, from `ChunkPool.lookup`."""

    cx0: int
    cy0: int
    table: np.ndarray  # (ny, nx) int64 slot of chunk (cx0 + j, cy0 + i)
    mpp: float = 0.25
    chunk_m: float = 64.0


class ChunkPool:
    """
    Fixed-size LRU pool of chunk rasters stored in contiguous slot arrays.

    Renderers turn world points into flat indices (`flat_index`) and gather any layer with
    ``layer_flat[idx]`` in one vectorised step, whatever chunks the points fall in. Level ``L``
    chunks have ``mpp * 4**L`` m/px (same pixel count, 16x the area per level): far-field
    samples of the ground renderer read level 1, everything else level 0.
    """

    def __init__(self, source: ChunkSource, chunk_px: int, mpp: float, slots: int):
        self.source = source
        self.n = int(chunk_px)
        self.mpp = float(mpp)
        self.chunk_m = self.n * self.mpp
        self.slots = int(slots)
        n = self.n
        self._shift = n.bit_length() - 1 if n & (n - 1) == 0 else None
        self.height = np.zeros((slots, n, n), np.float32)
        self.mat = np.zeros((slots, n, n), np.uint8)
        self.top = np.zeros((slots, n, n, 3), np.uint8)
        self.side = np.zeros((slots, n, n, 3), np.uint8)
        self.height_flat = self.height.reshape(-1)
        self.mat_flat = self.mat.reshape(-1)
        self.top_flat = self.top.reshape(-1, 3)
        self.side_flat = self.side.reshape(-1, 3)
        self._lru: OrderedDict[tuple[int, int, int], int] = OrderedDict()
        self._free = list(range(slots - 1, -1, -1))
        self.rasterized = 0  # chunks computed so far (cache misses)

    def level_mpp(self, level: int) -> float:
        """Metres per pixel of a level."""
        return self.mpp * 4.0 ** level

    def _load(self, key: tuple[int, int, int], pinned: set) -> int:
        slot = self._lru.get(key)
        if slot is not None:
            self._lru.move_to_end(key)
            return slot
        if self._free:
            slot = self._free.pop()
        else:
            victim = next((k for k in self._lru if k not in pinned), None)
            if victim is None:
                raise SimError(f'one render needs more than {self.slots} chunks; raise '
                               'WorldConfig.cache_chunks or render a smaller window')
            slot = self._lru.pop(victim)
        level, cx, cy = key
        mpp = self.level_mpp(level)
        lay = self.source.rasterize(cx * self.n * mpp, cy * self.n * mpp, self.n, mpp)
        self.height[slot], self.mat[slot] = lay.height, lay.mat
        self.top[slot], self.side[slot] = lay.top, lay.side
        self._lru[key] = slot
        self.rasterized += 1
        return slot

    def lookup(self, xmin: float, ymin: float, xmax: float, ymax: float,
               level: int = 0) -> Lookup:
        """Make sure every chunk touching the box is in the pool; return their slot table."""
        mpp = self.level_mpp(level)
        c = self.n * mpp
        cx0, cy0 = int(np.floor(xmin / c)), int(np.floor(ymin / c))
        cx1, cy1 = int(np.floor(xmax / c)), int(np.floor(ymax / c))
        keys = [(level, cx, cy) for cy in range(cy0, cy1 + 1) for cx in range(cx0, cx1 + 1)]
        if len(keys) > self.slots:
            raise SimError(f'window ({xmin:.0f}, {ymin:.0f}, {xmax:.0f}, {ymax:.0f}) needs '
                           f'{len(keys)} chunks but the pool holds {self.slots}; raise '
                           'WorldConfig.cache_chunks')
        pinned = set(keys)
        table = np.array([self._load(k, pinned) for k in keys], dtype=np.int64)
        return Lookup(cx0, cy0, table.reshape(cy1 - cy0 + 1, cx1 - cx0 + 1), mpp, c)

    def flat_index(self, x: np.ndarray, y: np.ndarray, lk: Lookup) -> np.ndarray:
        """World points (any shape, inside the looked-up box) -> flat pixel indices."""
        if x.shape != y.shape:
            raise ShapeError(f'x and y must have the same shape, got {x.shape}, {y.shape}')
        n = self.n
        ny, nx = lk.table.shape
        inv = float(1.0 / lk.mpp)
        gx = np.floor((x - float(lk.cx0 * lk.chunk_m)) * inv).astype(np.int64)
        gy = np.floor((y - float(lk.cy0 * lk.chunk_m)) * inv).astype(np.int64)
        np.clip(gx, 0, nx * n - 1, out=gx)
        np.clip(gy, 0, ny * n - 1, out=gy)
        if self._shift is not None:
            cx, ix = gx >> self._shift, gx & (n - 1)
            cy, iy = gy >> self._shift, gy & (n - 1)
        else:
            cx, ix = np.divmod(gx, n)
            cy, iy = np.divmod(gy, n)
        slot = lk.table.ravel()[cy * nx + cx]
        return (slot * n + iy) * n + ix

    def window(self, x0: float, y0: float, n: int) -> Layers:
        """Layers of an ``n`` x ``n`` window at the pool resolution (row 0 = south)."""
        g = (np.arange(n) + 0.5) * self.mpp
        xx, yy = np.meshgrid(x0 + g, y0 + g)
        lk = self.lookup(x0, y0, x0 + n * self.mpp, y0 + n * self.mpp)
        idx = self.flat_index(xx, yy, lk)
        return Layers(self.height_flat[idx], self.mat_flat[idx], self.top_flat[idx],
                      self.side_flat[idx])


def noise_texture(seed: int, size: int = 512) -> np.ndarray:
    """Tileable per-pixel texture noise ``(size, size)`` float32 in [-1, 1], from a seed."""
    rng = np.random.default_rng(seed)
    fine = rng.uniform(-1.0, 1.0, (size, size)).astype(np.float32)
    coarse = rng.uniform(-1.0, 1.0, (size // 16, size // 16)).astype(np.float32)
    coarse = np.kron(coarse, np.ones((16, 16), np.float32))
    # smooth the coarse part with a cheap separable box blur (wraps around: tileable)
    for axis in (0, 1):
        coarse = sum(np.roll(coarse, s, axis=axis) for s in range(-8, 8)) / 16.0
    return (0.5 * fine + 0.8 * coarse).clip(-1.0, 1.0).astype(np.float32)
