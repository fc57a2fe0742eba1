"""`TileDedup`: the distinct tile ids of the particles, without a sort."""

from __future__ import annotations

import numpy as np


class TileDedup:
    """
    Distinct tile ids ``(U,)`` (sorted) and each id's index into them ``(n,)``.

    Same result as ``np.unique(ids, return_inverse=True)`` in O(n + T) with two preallocated
    lookup tables of the database's ``num_tiles`` instead of a sort.
    """

    def __init__(self, num_tiles: int):
        self._mark = np.zeros(num_tiles, np.bool_)
        self._lut = np.zeros(num_tiles, np.int64)

    def __call__(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Tile ids ``(n,)`` (all >= 0) -> distinct ids ``(U,)`` and indices ``(n,)``."""
        self._mark[ids] = True
        uniq = np.flatnonzero(self._mark)
        self._mark[uniq] = False
        self._lut[uniq] = np.arange(uniq.size)
        return uniq, self._lut[ids]
