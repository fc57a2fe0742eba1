"""
Vector features of an imported OpenStreetMap city and their on-demand chunk rasteriser.

Features are flat numpy arrays (saved as ``features.npz``, no pickle): polygon rings with their
feature index, per-feature kind/material/height/colours and bounding boxes, tree points, and the
full road graph (the world's `road_network` is its largest connected component).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rewag_ros.base.errors import SimError
from rewag_ros.sim import materials as M
from rewag_ros.sim.drawing import Canvas, draw_roads, draw_trees, junction_clearance
from rewag_ros.sim.hashing import hash_u64, hash_uniform
from rewag_ros.sim.raster import Layers, noise_texture
from rewag_ros.sim.roads import RoadNetwork

BUILDING, AREA = 0, 1


@dataclass
class OsmFeatures:
    """Flat arrays: rings ``ring_xy (V, 2)`` split at ``ring_start (R+1,)``, features ``(F,)``."""

    ring_xy: np.ndarray
    ring_start: np.ndarray
    ring_feature: np.ndarray
    kind: np.ndarray
    mat: np.ndarray
    height: np.ndarray
    wooded: np.ndarray
    uid: np.ndarray
    bbox: np.ndarray          # (F, 4) xmin, ymin, xmax, ymax
    trees: np.ndarray         # (T, 2)

    @staticmethod
    def builder() -> _Builder:
        """Return an empty builder."""
        return _Builder()

    def rings_of(self, f: int) -> list[np.ndarray]:
        """Rings ``(K, 2)`` of feature ``f`` (exterior and holes; even-odd filled)."""
        sel = np.nonzero(self.ring_feature == f)[0]
        return [self.ring_xy[self.ring_start[r]:self.ring_start[r + 1]] for r in sel]

    def save(self, path: str | Path, net: RoadNetwork) -> Path:
        """Write features and the full road graph to ``.npz``."""
        arrays = {k: getattr(self, k) for k in self.__dataclass_fields__}
        np.savez_compressed(Path(path), **arrays, net_nodes=net.nodes, net_edges=net.edges,
                            net_class=net.edge_class, net_width=net.edge_width_m)
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> tuple[OsmFeatures, RoadNetwork]:
        """Read what `save` wrote."""
        try:
            with np.load(Path(path), allow_pickle=False) as z:
                feats = cls(**{k: z[k] for k in cls.__dataclass_fields__})
                net = RoadNetwork(z['net_nodes'], z['net_edges'], z['net_class'],
                                  z['net_width'])
        except (OSError, KeyError, ValueError) as exc:
            raise SimError(f'cannot read OSM features {path}: {exc}') from exc
        return feats, net


class _Builder:
    def __init__(self):
        self.rings, self.ring_f = [], []
        self.kind, self.mat, self.height, self.wooded, self.uid = [], [], [], [], []
        self.trees = []

    def _add(self, rings, kind, mat, height, wooded, uid):
        rings = [(r, hole) for r, hole in rings if len(r) >= 3]
        if not rings:
            return
        f = len(self.kind)
        for r, _ in rings:
            self.rings.append(r)
            self.ring_f.append(f)
        self.kind.append(kind), self.mat.append(mat), self.height.append(height)
        self.wooded.append(wooded), self.uid.append(uid)

    def add_building(self, rings, height: float, uid: int) -> None:
        self._add(rings, BUILDING, M.BUILDING, height, False, uid)

    def add_area(self, rings, mat: int, wooded: bool) -> None:
        self._add(rings, AREA, mat, 0.0, wooded, len(self.kind))

    def add_tree_line(self, xy: np.ndarray) -> None:
        if len(xy) == 1:
            self.trees.append(xy)
            return
        for a, b in itertools.pairwise(xy):
            n = max(1, int(np.hypot(*(b - a)) // 8.0))
            self.trees.append(a + np.linspace(0, 1, n, endpoint=False)[:, None] * (b - a))

    def build(self) -> OsmFeatures:
        lens = [len(r) for r in self.rings]
        ring_xy = np.concatenate(self.rings) if self.rings else np.zeros((0, 2))
        start = np.concatenate([[0], np.cumsum(lens)]).astype(np.int64)
        ring_f = np.array(self.ring_f, np.int64)
        nf = len(self.kind)
        bbox = np.zeros((nf, 4))
        bbox[:, :2], bbox[:, 2:] = np.inf, -np.inf
        for r, f in enumerate(ring_f):
            pts = ring_xy[start[r]:start[r + 1]]
            bbox[f, :2] = np.minimum(bbox[f, :2], pts.min(0))
            bbox[f, 2:] = np.maximum(bbox[f, 2:], pts.max(0))
        area = np.prod(bbox[:, 2:] - bbox[:, :2], axis=1) if nf else np.zeros(0)
        # buildings after areas; big areas first so small ones are drawn on top
        order = np.lexsort((-area, np.array(self.kind) == BUILDING)) if nf else np.zeros(0, int)
        remap = np.empty(nf, np.int64)
        remap[order] = np.arange(nf)
        trees = np.concatenate(self.trees) if self.trees else np.zeros((0, 2))
        return OsmFeatures(ring_xy, start, remap[ring_f] if nf else ring_f,
                           np.array(self.kind, np.int64)[order].reshape(-1),
                           np.array(self.mat, np.int64)[order].reshape(-1),
                           np.array(self.height, np.float32)[order].reshape(-1),
                           np.array(self.wooded, bool)[order].reshape(-1),
                           np.array(self.uid, np.int64)[order].reshape(-1), bbox[order],
                           trees)


class OsmRasterizer:
    """Makes `Layers` for any window of an imported OSM city."""

    def __init__(self, feats: OsmFeatures, net: RoadNetwork, seed: int):
        self.f, self.net, self.seed = feats, net, int(seed)
        self.clear = junction_clearance(net)
        self.noise = noise_texture(seed)
        h = hash_u64(seed, 60, feats.uid)
        self.roof = M.ROOF_PALETTE[(h % np.uint64(len(M.ROOF_PALETTE))).astype(np.int64)]
        self.facade = M.FACADE_PALETTE[((h >> np.uint64(8)) %
                                        np.uint64(len(M.FACADE_PALETTE))).astype(np.int64)]
        self.wood_trees = self._forest_trees()

    def save_features(self, path: Path) -> Path:
        """Write ``features.npz`` (called by `World.save`)."""
        return self.f.save(path, self.net)

    def _forest_trees(self) -> np.ndarray:
        """Trees on a jittered 7 m lattice inside wooded areas (deterministic)."""
        import cv2
        pts = []
        for f in np.nonzero(self.f.wooded)[0]:
            x0, y0, x1, y1 = self.f.bbox[f]
            gx, gy = np.meshgrid(np.arange(np.floor(x0 / 7), np.ceil(x1 / 7)),
                                 np.arange(np.floor(y0 / 7), np.ceil(y1 / 7)))
            c = np.stack([gx.ravel(), gy.ravel()], 1)
            jit = hash_uniform(self.seed, 61, c[:, 0].astype(np.int64), c[:, 1].astype(np.int64))
            p = (c + 0.2 + 0.6 * np.stack([jit, 1 - jit], 1)) * 7.0
            inside = np.zeros(len(p), bool)
            for ring in self.f.rings_of(f):
                r32 = ring.astype(np.float32)[:, None]
                inside ^= np.array([cv2.pointPolygonTest(r32, (float(a), float(b)), False) > 0
                                    for a, b in p])
            pts.append(p[inside])
        return np.concatenate(pts) if pts else np.zeros((0, 2))

    def rasterize(self, x0: float, y0: float, n: int, mpp: float) -> Layers:
        """Layers of the ``n`` x ``n`` window with south-west corner ``(x0, y0)``."""
        import cv2
        f = self.f
        cv = Canvas(x0, y0, n, mpp)
        x1, y1 = x0 + n * mpp, y0 + n * mpp
        hit = np.nonzero((f.bbox[:, 0] <= x1) & (f.bbox[:, 2] >= x0) &
                         (f.bbox[:, 1] <= y1) & (f.bbox[:, 3] >= y0))[0]
        mat = np.full((n, n), M.PLAZA, np.uint8)
        for k in hit[f.kind[hit] == AREA]:
            cv.polygons(mat, f.rings_of(k), int(f.mat[k]))
        ed = self.net.edges_near(x0, y0, x1, y1, 2.0)
        draw_roads(cv, mat, self.net, ed, self.clear)
        bids = hit[f.kind[hit] == BUILDING]
        idmap = np.zeros((n, n), np.uint16)
        for j, k in enumerate(bids[:65000]):
            cv.polygons(idmap, f.rings_of(k), j + 1)
        gx = np.floor(cv.xs / mpp).astype(np.int64)
        gy = np.floor(cv.ys / mpp).astype(np.int64)
        size = self.noise.shape[0]
        noise = self.noise[np.ix_(gy % size, gx % size)]
        lay = Layers.empty(n)
        bld = idmap > 0
        mat[bld] = M.BUILDING
        lay.mat = mat
        tex = M.ALBEDO[mat] * (1.0 + (M.TEXTURE[mat] * noise)[..., None])
        lay.top = np.clip(tex, 0, 255).astype(np.uint8)
        lay.side = lay.top.copy()
        if np.any(bld):
            b = bids[idmap[bld].astype(np.int64) - 1]
            edge = np.zeros((n, n), bool)
            edge[1:] |= idmap[1:] != idmap[:-1]
            edge[:-1] |= idmap[:-1] != idmap[1:]
            edge[:, 1:] |= idmap[:, 1:] != idmap[:, :-1]
            edge[:, :-1] |= idmap[:, :-1] != idmap[:, 1:]
            shade = np.where(edge[bld], 0.78, 1.0) * (1.0 + 0.04 * noise[bld])
            lay.height[bld] = f.height[b]
            lay.top[bld] = np.clip(self.roof[b] * shade[:, None], 0, 255).astype(np.uint8)
            lay.side[bld] = self.facade[b].astype(np.uint8)
        trees = np.concatenate([f.trees, self.wood_trees])
        if len(trees):
            near = ((trees[:, 0] > x0 - 6) & (trees[:, 0] < x1 + 6) &
                    (trees[:, 1] > y0 - 6) & (trees[:, 1] < y1 + 6))
            t = trees[near]
            h = hash_u64(self.seed, 62, np.round(t[:, 0] * 4).astype(np.int64),
                         np.round(t[:, 1] * 4).astype(np.int64))
            u = (h & np.uint64(0xFFFF)).astype(np.float32) / 65536.0
            v = ((h >> np.uint64(16)) & np.uint64(0xFFFF)).astype(np.float32) / 65536.0
            radius = 2.2 + 1.8 * u
            colour = M.TREE_PALETTE[(v * len(M.TREE_PALETTE)).astype(np.int64)]
            draw_trees(cv, lay, t, radius, 6.0 + 7.0 * v, colour)
        del cv2
        return lay
