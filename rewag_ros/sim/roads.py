"""
Road network graph shared by the rasteriser, the drive route planner and the pair sampler.

Road classes (``edge_class``): 0 motorway, 1 primary, 2 secondary, 3 residential, 4 service.
The rasters draw every edge as a straight band of ``edge_width_m`` centred on the segment between
its two nodes, so a vehicle following the node polyline drives on the road.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numpy as np

from rewag_ros.base.errors import ShapeError, SimError

CLASS_NAMES = ('motorway', 'primary', 'secondary', 'residential', 'service')
CLASS_LANES = np.array([4, 4, 2, 2, 1], dtype=np.int64)
SIDEWALK_M = np.array([0.0, 3.5, 3.0, 2.5, 0.0], dtype=np.float32)


@dataclass(frozen=True)
class RoadNetwork:
    """Undirected road graph: ``nodes (N, 2)`` metres ENU, ``edges (E, 2)`` node indices."""

    nodes: np.ndarray          # (N, 2) float64
    edges: np.ndarray          # (E, 2) int64
    edge_class: np.ndarray     # (E,) int64 in [0, 4]
    edge_width_m: np.ndarray   # (E,) float32 carriageway width

    def __post_init__(self):
        n, e = np.asarray(self.nodes), np.asarray(self.edges)
        if n.ndim != 2 or n.shape[1] != 2 or e.ndim != 2 or e.shape[1] != 2:
            raise ShapeError(f'nodes must be (N, 2) and edges (E, 2), got {n.shape}, {e.shape}')
        if len(self.edge_class) != len(e) or len(self.edge_width_m) != len(e):
            raise ShapeError('edge_class and edge_width_m must have one entry per edge')
        if len(e) and (e.min() < 0 or e.max() >= len(n)):
            raise SimError('road network edges reference missing nodes')

    @property
    def num_edges(self) -> int:
        """Return the number of edges E."""
        return len(self.edges)

    @cached_property
    def _segments(self) -> tuple[np.ndarray, np.ndarray]:
        a, b = self.nodes[self.edges[:, 0]], self.nodes[self.edges[:, 1]]
        a.flags.writeable = b.flags.writeable = False   # shared cache: read-only
        return a, b

    @cached_property
    def _boxes(self) -> tuple[np.ndarray, np.ndarray]:
        a, b = self._segments
        pad = (0.5 * self.edge_width_m + self.sidewalk_m())[:, None]
        return np.minimum(a, b) - pad, np.maximum(a, b) + pad

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """Edge end points ``(E, 2)``, ``(E, 2)`` (cached; do not modify)."""
        return self._segments

    def edge_length_m(self) -> np.ndarray:
        """Length of every edge ``(E,)``."""
        a, b = self.segments()
        return np.hypot(*(b - a).T)

    def sidewalk_m(self) -> np.ndarray:
        """Sidewalk width on each side of every edge ``(E,)``."""
        return SIDEWALK_M[self.edge_class]

    def edges_near(self, xmin: float, ymin: float, xmax: float, ymax: float,
                   margin: float = 0.0) -> np.ndarray:
        """Return the indices of edges whose band (width, sidewalks, margin) may touch the box."""
        lo, hi = self._boxes
        keep = ((lo[:, 0] <= xmax + margin) & (hi[:, 0] >= xmin - margin) &
                (lo[:, 1] <= ymax + margin) & (hi[:, 1] >= ymin - margin))
        return np.nonzero(keep)[0]

    def distance(self, points, edge_idx: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """
        Points ``(P, 2)`` -> (distance to the nearest edge centre line ``(P,)``, its index).

        ``edge_idx`` restricts the search to a subset of edges (e.g. from `edges_near`).
        """
        idx = np.arange(self.num_edges) if edge_idx is None else np.asarray(edge_idx)
        a, b = self.segments()
        return segment_distance(points, a[idx], b[idx], idx)

    def clearance(self, points, edge_idx: np.ndarray | None = None) -> np.ndarray:
        """Points ``(P, 2)`` -> distance ``(P,)`` to the nearest carriageway edge (< 0 on it)."""
        idx = np.arange(self.num_edges) if edge_idx is None else np.asarray(edge_idx)
        a, b = self.segments()
        return segment_distance(points, a[idx], b[idx], idx,
                                0.5 * self.edge_width_m[idx])[0]

    def on_road(self, points) -> np.ndarray:
        """Bool ``(P,)``: the point lies on a carriageway."""
        d, e = self.distance(points)
        return (e >= 0) & (d <= 0.5 * self.edge_width_m[np.maximum(e, 0)])

    def degree(self) -> np.ndarray:
        """Node degrees ``(N,)``."""
        return np.bincount(self.edges.reshape(-1), minlength=len(self.nodes))

    def save(self, path: str | Path) -> Path:
        """Write as ``.npz`` (no pickle)."""
        path = Path(path)
        np.savez(path, nodes=self.nodes, edges=self.edges, edge_class=self.edge_class,
                 edge_width_m=self.edge_width_m)
        return path

    @classmethod
    def load(cls, path: str | Path) -> RoadNetwork:
        """Read a network written by `save`."""
        try:
            with np.load(Path(path), allow_pickle=False) as z:
                return cls(z['nodes'].astype(np.float64), z['edges'].astype(np.int64),
                           z['edge_class'].astype(np.int64), z['edge_width_m'].astype(np.float32))
        except (OSError, KeyError, ValueError) as exc:
            raise SimError(f'cannot read road network {path}: {exc}') from exc


def largest_component(net: RoadNetwork) -> RoadNetwork:
    """Keep the largest connected component and drop unused nodes."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    n = len(net.nodes)
    if net.num_edges == 0:
        raise SimError('the road network has no edges')
    g = coo_matrix((np.ones(net.num_edges), (net.edges[:, 0], net.edges[:, 1])), shape=(n, n))
    _, label = connected_components(g, directed=False)
    used = np.zeros(n, bool)
    used[net.edges.reshape(-1)] = True
    big = np.bincount(label[used]).argmax()
    keep_e = label[net.edges[:, 0]] == big
    keep_n = (label == big) & used
    remap = np.cumsum(keep_n) - 1
    return RoadNetwork(net.nodes[keep_n], remap[net.edges[keep_e]], net.edge_class[keep_e],
                       net.edge_width_m[keep_e])


def segment_distance(points, a: np.ndarray, b: np.ndarray, ids: np.ndarray | None = None,
                     half_width: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """
    Points ``(P, 2)`` vs segments ``a, b (S, 2)`` -> (min distance ``(P,)``, id ``(P,)``).

    With ``half_width (S,)`` the distance is to the band of that half width around each segment.
    Ids are ``ids[s]`` of the nearest segment (``-1`` when there are no segments).
    """
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    ids = np.arange(len(a)) if ids is None else np.asarray(ids)
    best = np.full(len(p), np.inf)
    arg = np.full(len(p), -1, dtype=np.int64)
    for start in range(0, len(a), 256):  # bounded memory for large networks
        aa, bb = a[start:start + 256], b[start:start + 256]
        ab = bb - aa
        rel = p[:, None] - aa[None]
        t = np.einsum('pej,ej->pe', rel, ab) / np.maximum(np.einsum('ej,ej->e', ab, ab), 1e-12)
        t = np.clip(t, 0.0, 1.0)
        dv = rel - t[..., None] * ab[None]
        d = np.sqrt(dv[..., 0] ** 2 + dv[..., 1] ** 2)
        if half_width is not None:
            d = d - half_width[start:start + 256][None]
        j = np.argmin(d, axis=1)
        dj = d[np.arange(len(p)), j]
        better = dj < best
        best[better] = dj[better]
        arg[better] = ids[start + j[better]]
    return best, arg
