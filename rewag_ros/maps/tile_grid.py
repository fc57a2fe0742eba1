"""
Regular grid of square, non-overlapping satellite tiles in the ENU map frame.

Tile ``(ix, iy)`` covers ``x in [x0 + ix*s, x0 + (ix+1)*s)`` and ``y in [y0 + iy*s, ...)``, with
``(x0, y0)`` the south-west corner of the grid. Its flat id is ``iy * nx + ix``. Offsets of a point
from its tile centre are in metres (east, north).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rewag_ros.base.errors import GeometryError, ShapeError


def _as_points(xy) -> np.ndarray:
    xy = np.asarray(xy, dtype=float)
    if xy.ndim == 1 and xy.shape[0] == 2:
        xy = xy[None]
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ShapeError(f'points must have shape (N, 2), got {xy.shape}')
    return xy


@dataclass(frozen=True)
class TileGrid:
    """Square ``tile_size_m`` tiles, ``nx`` columns (east) by ``ny`` rows (north), SW origin."""

    tile_size_m: float
    nx: int
    ny: int
    x0: float = 0.0
    y0: float = 0.0

    def __post_init__(self):
        if not self.tile_size_m > 0:
            raise GeometryError(f'tile_size_m must be > 0, got {self.tile_size_m}')
        if self.nx < 1 or self.ny < 1:
            raise GeometryError(f'grid shape must be at least 1x1, got {self.nx}x{self.ny}')

    @classmethod
    def covering(cls, xmin: float, ymin: float, xmax: float, ymax: float,
                 tile_size_m: float) -> TileGrid:
        """Largest grid of whole tiles inside the given bounds (partial edge tiles dropped)."""
        nx = int(np.floor((xmax - xmin) / tile_size_m + 1e-9))
        ny = int(np.floor((ymax - ymin) / tile_size_m + 1e-9))
        if nx < 1 or ny < 1:
            raise GeometryError(f'bounds {(xmin, ymin, xmax, ymax)} hold no whole '
                                f'{tile_size_m} m tile')
        return cls(float(tile_size_m), nx, ny, float(xmin), float(ymin))

    @property
    def num_tiles(self) -> int:
        return self.nx * self.ny

    @property
    def shape(self) -> tuple[int, int]:
        """(ny, nx): rows by columns."""
        return self.ny, self.nx

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) in metres."""
        s = self.tile_size_m
        return self.x0, self.y0, self.x0 + self.nx * s, self.y0 + self.ny * s

    def index(self, xy) -> np.ndarray:
        """Points ``(N, 2)`` -> integer tile indices ``(N, 2)`` as (ix, iy); may be off-grid."""
        xy = _as_points(xy)
        return np.floor((xy - (self.x0, self.y0)) / self.tile_size_m).astype(np.int64)

    def contains(self, xy) -> np.ndarray:
        """Points ``(N, 2)`` -> bool ``(N,)``: inside the grid."""
        ij = self.index(xy)
        return (ij[:, 0] >= 0) & (ij[:, 0] < self.nx) & (ij[:, 1] >= 0) & (ij[:, 1] < self.ny)

    def flat_index(self, xy) -> np.ndarray:
        """Points ``(N, 2)`` -> flat tile id ``(N,)`` (``-1`` outside the grid)."""
        ij = self.index(xy)
        flat = ij[:, 1] * self.nx + ij[:, 0]
        return np.where(self.contains(xy), flat, -1)

    def ij_of_flat(self, flat) -> np.ndarray:
        """Flat ids ``(N,)`` -> (ix, iy) ``(N, 2)``."""
        flat = np.asarray(flat, dtype=np.int64)
        if np.any((flat < 0) | (flat >= self.num_tiles)):
            raise GeometryError(f'tile id out of range [0, {self.num_tiles})')
        return np.stack([flat % self.nx, flat // self.nx], axis=-1)

    def center(self, ij) -> np.ndarray:
        """Tile indices ``(N, 2)`` -> tile centres ``(N, 2)`` in metres."""
        ij = np.asarray(ij, dtype=float).reshape(-1, 2)
        return (self.x0, self.y0) + (ij + 0.5) * self.tile_size_m

    def center_of_flat(self, flat) -> np.ndarray:
        """Flat ids ``(N,)`` -> tile centres ``(N, 2)``."""
        return self.center(self.ij_of_flat(flat))

    def offset_from_center(self, xy) -> np.ndarray:
        """Points ``(N, 2)`` -> offset (east, north) in metres from their own tile's centre."""
        xy = _as_points(xy)
        return xy - self.center(self.index(xy))

    def tile_bounds(self, ij) -> np.ndarray:
        """Tile indices ``(N, 2)`` -> (xmin, ymin, xmax, ymax) ``(N, 4)``."""
        lo = (self.x0, self.y0) + np.asarray(ij, dtype=float).reshape(-1, 2) * self.tile_size_m
        return np.concatenate([lo, lo + self.tile_size_m], axis=1)

    def to_dict(self) -> dict:
        return {'tile_size_m': self.tile_size_m, 'nx': self.nx, 'ny': self.ny,
                'x0': self.x0, 'y0': self.y0}
