"""
Which particles the reported pose is the mean of (``estimate``, `ESTIMATES`).

``mean`` is the weighted mean of the whole cloud. While the cloud still has a remote remainder
(a global search that has found the place, with a few far hypotheses keeping some weight), that
mean lies between the modes, often more than a tile from every particle. ``cluster`` reports
the mean of the heaviest cluster instead, as AMCL does: the particles are binned into cells of
``cell_m`` (the convergence spread, one tile), the cell with the largest total weight is found,
and the pose is the weighted mean of the particles in it and its 8 neighbours. The covariance
and the spread stay those of the whole cloud, taken about the reported pose, so a multimodal
cloud never gets a tight covariance: only the point moves.
"""

from __future__ import annotations

import numpy as np

from rewag_ros.base.errors import GeometryError, ShapeError, check_registry
from rewag_ros.localization.cloud_kernel import cluster_weights

DENSE_CELLS = 1 << 20   # below this many cells in the particles' bounding box, bin densely

ESTIMATES = {
    'mean': 'weighted mean of all particles',
    'cluster': "weighted mean of the heaviest tile-sized cell's 3 x 3 neighbourhood (AMCL)",
}


def point_weights(name: str, xy: np.ndarray, w: np.ndarray, cell_m: float) -> np.ndarray:
    """
    Weights ``(N,)`` (summing to 1) whose mean over ``xy`` is the reported position.

    ``xy``: ``(N, 2)`` particle positions (m); ``w``: ``(N,)`` normalised weights; ``cell_m``:
    the cluster cell (m). ``mean`` returns ``w`` itself.
    """
    check_registry(ESTIMATES, name, 'estimate')
    if xy.ndim != 2 or xy.shape[1] != 2 or w.shape != (xy.shape[0],):
        raise ShapeError(f'point_weights: need xy (N, 2) and w (N,), got {xy.shape}, {w.shape}')
    if name == 'mean' or xy.shape[0] == 0:
        return w
    # a tile DB's extent: every cell keyed over the bounding box, in compiled loops
    kept = cluster_weights(xy, w, cell_m, DENSE_CELLS)
    if kept is None:
        if not np.isfinite(xy).all():
            raise GeometryError('point_weights: particle positions must be finite')
        kept = _sparse_cluster(xy, w, cell_m)
    total = kept.sum()
    return kept / total if total > 0 else w


def _sparse_cluster(xy: np.ndarray, w: np.ndarray, cell_m: float) -> np.ndarray:
    """`cluster_weights` for particles spread far beyond a tile DB: only occupied cells."""
    # cell indices per column, as whole floats (exact below 2**53): no (N, 2) int temporaries
    i = np.floor(xy[:, 0] / cell_m)
    j = np.floor(xy[:, 1] / cell_m)
    i -= i.min()
    j -= j.min()
    key = (i * (int(j.max()) + 1) + j).astype(np.int64)
    _, inv = np.unique(key, return_inverse=True)
    first = np.flatnonzero(inv == np.argmax(np.bincount(inv, weights=w)))[0]
    near = (np.abs(i - i[first]) <= 1) & (np.abs(j - j[first]) <= 1)
    return np.where(near, w, 0.0)
