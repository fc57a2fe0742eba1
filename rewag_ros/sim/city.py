"""
Procedural city plan: a perturbed street grid with diagonal and curved roads, water, land use.

The plan is small (lines, graph, per-block tables) and built in well under a second even for a
15 km city; the pixels are produced later, chunk by chunk, by `rewag_ros.sim.city_raster`.
The city is the square ``[-S/2, S/2]^2`` (metres, ENU) centred on the geodetic origin.
"""

from __future__ import annotations

import itertools

import numpy as np

from rewag_ros.io.osm import ROAD_CLASS_WIDTH_M
from rewag_ros.sim.config import WorldConfig
from rewag_ros.sim.hashing import hash_uniform, stream
from rewag_ros.sim.roads import RoadNetwork, largest_component

BUILDINGS, PERIMETER, PARK, PARKING, OPEN, PLAZA = range(6)
LANDUSE_NAMES = ('buildings', 'perimeter', 'park', 'parking', 'open', 'plaza')


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _grid_lines(rng, half: float, lo: float, hi: float) -> np.ndarray:
    xs, x = [], -half + rng.uniform(5.0, 0.5 * lo)
    while x < half - 5.0:
        xs.append(x)
        x += rng.uniform(lo, hi)
    return np.array(xs)


def _count(rate: float, rng) -> int:
    return int(np.floor(rate + rng.uniform()))


def _clip_runs(pts: np.ndarray, half: float) -> list[np.ndarray]:
    """Split a polyline into its runs inside the square [-half, half]^2."""
    inside = np.all(np.abs(pts) <= half, axis=1)
    runs, cur = [], []
    for p, ok in zip(pts, inside):
        if ok:
            cur.append(p)
        elif cur:
            runs.append(np.array(cur))
            cur = []
    if cur:
        runs.append(np.array(cur))
    return [r for r in runs if len(r) >= 2]


def planarize(nodes: np.ndarray, edges: np.ndarray, cls: np.ndarray,
              polylines: list[tuple[np.ndarray, int]], snap_m: float = 2.5):
    """
    Insert polylines into a planar graph, adding junction nodes where they cross edges.

    Returns (nodes (N', 2), edges (E', 2), cls (E',)).
    """
    nodes = [tuple(p) for p in nodes]
    seg_a, seg_b, seg_cls, seg_ends = [], [], [], []
    for e, c in zip(edges, cls):
        seg_a.append(nodes[e[0]]), seg_b.append(nodes[e[1]])
        seg_cls.append(c), seg_ends.append((e[0], e[1]))
    n_grid = len(seg_a)
    for pts, c in polylines:
        ids = list(range(len(nodes), len(nodes) + len(pts)))
        nodes.extend(tuple(p) for p in pts)
        for k in range(len(pts) - 1):
            seg_a.append(tuple(pts[k])), seg_b.append(tuple(pts[k + 1]))
            seg_cls.append(c), seg_ends.append((ids[k], ids[k + 1]))
    A, B = np.array(seg_a), np.array(seg_b)
    splits: dict[int, list[tuple[float, int]]] = {}
    lo, hi = np.minimum(A, B), np.maximum(A, B)
    for m in range(n_grid, len(A)):
        cand = np.nonzero((lo[:, 0] <= hi[m, 0]) & (hi[:, 0] >= lo[m, 0]) &
                          (lo[:, 1] <= hi[m, 1]) & (hi[:, 1] >= lo[m, 1]))[0]
        cand = cand[(cand < n_grid) | (cand > m)]
        cand = cand[[seg_ends[c][0] not in seg_ends[m] and seg_ends[c][1] not in seg_ends[m]
                     for c in cand]] if len(cand) else cand
        if not len(cand):
            continue
        p, r = A[m], B[m] - A[m]
        q, s = A[cand], B[cand] - A[cand]
        den = _cross(r[None], s)
        ok = np.abs(den) > 1e-9
        den = np.where(ok, den, 1.0)
        t = _cross(q - p, s) / den
        u = _cross(q - p, r[None]) / den
        hit = ok & (t > 0) & (t < 1) & (u > 0) & (u < 1)
        for c, tt, uu in zip(cand[hit], t[hit], u[hit]):
            seg_len = np.hypot(*s[np.nonzero(cand == c)[0][0]])
            if uu * seg_len < snap_m:
                node = seg_ends[c][0]
            elif (1 - uu) * seg_len < snap_m:
                node = seg_ends[c][1]
            else:
                node = len(nodes)
                nodes.append(tuple(p + tt * r))
                splits.setdefault(int(c), []).append((float(uu), node))
            splits.setdefault(m, []).append((float(tt), node))
    out_e, out_c = [], []
    for k, (i0, i1) in enumerate(seg_ends):
        chain = [i0] + [nd for _, nd in sorted(splits.get(k, []))] + [i1]
        for u0, u1 in itertools.pairwise(chain):
            if u0 != u1:
                out_e.append((u0, u1))
                out_c.append(seg_cls[k])
    return np.array(nodes, dtype=np.float64), np.array(out_e, dtype=np.int64), \
        np.array(out_c, dtype=np.int64)


class CityPlan:
    """Everything of a procedural city except its pixels (deterministic in the seed)."""

    def __init__(self, cfg: WorldConfig):
        self.cfg = cfg
        c = cfg.city
        self.seed = int(cfg.seed)
        self.size_m = cfg.size_km * 1000.0
        half = 0.5 * self.size_m
        self.half = half
        rng = stream(self.seed, 1)
        X = _grid_lines(rng, half, c.block_min_m, c.block_max_m)
        Y = _grid_lines(rng, half, c.block_min_m, c.block_max_m)
        self.X, self.Y = X, Y
        # block edges incl. an outer margin block on every side
        self.Xe = np.concatenate([[-half - 1e4], X, [half + 1e4]])
        self.Ye = np.concatenate([[-half - 1e4], Y, [half + 1e4]])
        self._build_water(rng)
        self._build_network(rng)
        self._build_blocks()

    # --- water -------------------------------------------------------------------------------
    def _build_water(self, rng) -> None:
        c, half, S = self.cfg.city, self.half, self.size_m
        self.river = np.zeros((0, 2))
        self._river_tree = None
        if c.river and S >= 800.0:
            ang = rng.uniform(0, np.pi)
            off = rng.uniform(-0.2, 0.2) * S
            amp = min(0.08 * S, 400.0) * rng.uniform(0.5, 1.0)
            lam = S * rng.uniform(0.5, 1.0)
            phase = rng.uniform(0, 2 * np.pi)
            s = np.arange(-0.75 * S, 0.75 * S, 15.0)
            lat = off + amp * np.sin(2 * np.pi * s / lam + phase)
            d, n = np.array([np.cos(ang), np.sin(ang)]), np.array([-np.sin(ang), np.cos(ang)])
            self.river = s[:, None] * d + lat[:, None] * n
        self.lakes = []
        for _ in range(_count(c.lakes_per_km2 * (S / 1000.0) ** 2, rng)):
            r0 = rng.uniform(50.0, 150.0)
            ctr = rng.uniform(-half + r0, half - r0, 2)
            th = np.linspace(0, 2 * np.pi, 40, endpoint=False)
            k = np.arange(1, 4)
            wob = (rng.uniform(-0.12, 0.12, 3)[:, None] *
                   np.cos(k[:, None] * th[None] + rng.uniform(0, 6.3, 3)[:, None])).sum(0)
            rad = r0 * (1.0 + wob)
            self.lakes.append(ctr + np.stack([np.cos(th), np.sin(th)], 1) * rad[:, None])

    def water_distance(self, pts) -> np.ndarray:
        """Signed-ish distance ``(P,)`` to water: < 0 inside a river or lake (approximate)."""
        pts = np.asarray(pts, dtype=float).reshape(-1, 2)
        d = np.full(len(pts), np.inf)
        if len(self.river):
            if self._river_tree is None:
                from scipy.spatial import cKDTree
                seg = np.hypot(*np.diff(self.river, axis=0).T)
                s = np.concatenate([[0.0], np.cumsum(seg)])
                q = np.arange(0.0, s[-1], 1.0)
                dense = np.stack([np.interp(q, s, self.river[:, 0]),
                                  np.interp(q, s, self.river[:, 1])], 1)
                self._river_tree = cKDTree(dense)
            dr = self._river_tree.query(pts, distance_upper_bound=300.0)[0]  # inf if far
            d = np.minimum(d, dr - 0.5 * self.cfg.city.river_width_m)
        for poly in self.lakes:
            ctr = poly.mean(0)
            rad = np.hypot(*(poly - ctr).T).mean()
            d = np.minimum(d, np.hypot(*(pts - ctr).T) - rad)
        return d

    # --- roads -------------------------------------------------------------------------------
    def _line_class(self, k: int, salt: int) -> int:
        every = max(1, self.cfg.city.main_every)
        if k % every == 0:
            return 1
        if k % every == every // 2 and hash_uniform(self.seed, 3, salt, k) < 0.5:
            return 2
        return 3

    def _build_network(self, rng) -> None:
        c, half, S = self.cfg.city, self.half, self.size_m
        nx, ny = len(self.X), len(self.Y)
        gx, gy = np.meshgrid(self.X, self.Y)
        jit = rng.uniform(-c.node_jitter_m, c.node_jitter_m, (ny, nx, 2))
        nodes = np.stack([gx, gy], -1) + jit
        nodes = nodes.reshape(-1, 2)
        idx = np.arange(nx * ny).reshape(ny, nx)
        edges, cls = [], []
        for j in range(ny):                       # east-west streets along line Y[j]
            k = self._line_class(j, 1)
            for i in range(nx - 1):
                edges.append((idx[j, i], idx[j, i + 1]))
                cls.append(k)
        for i in range(nx):                       # north-south streets along line X[i]
            k = self._line_class(i, 2)
            for j in range(ny - 1):
                edges.append((idx[j, i], idx[j + 1, i]))
                cls.append(k)
        edges, cls = np.array(edges, dtype=np.int64).reshape(-1, 2), np.array(cls, np.int64)
        drop = (cls == 3) & (rng.uniform(size=len(cls)) < c.edge_drop_prob)
        edges, cls = edges[~drop], cls[~drop]
        polys = []
        for _ in range(_count(c.diagonals_per_km * S / 1000.0, rng)):
            p = rng.uniform(-0.3, 0.3, 2) * S
            ang = np.deg2rad(rng.uniform(20, 70) + 90 * rng.integers(0, 2))
            s = np.arange(-1.5 * S, 1.5 * S, 40.0)
            pts = p + s[:, None] * np.array([np.cos(ang), np.sin(ang)])
            polys += [(r, 2) for r in _clip_runs(pts, half - 2.0)]
        for _ in range(_count(c.curved_per_km * S / 1000.0, rng)):
            R = rng.uniform(0.3, 0.7) * S
            ctr = rng.uniform(-0.5, 0.5, 2) * S
            th0, span = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(40, 100))
            th = np.arange(th0, th0 + span, 30.0 / R)
            pts = ctr + R * np.stack([np.cos(th), np.sin(th)], 1)
            polys += [(r, int(rng.choice([2, 3]))) for r in _clip_runs(pts, half - 2.0)]
        nodes, edges, cls = planarize(nodes, edges, cls, polys)
        # no roads in lakes; only main roads and some others bridge the river
        a, b = nodes[edges[:, 0]], nodes[edges[:, 1]]
        mid = 0.5 * (a + b)
        wet = np.minimum(self.water_distance(mid), np.minimum(self.water_distance(a),
                                                              self.water_distance(b)))
        in_lake = np.zeros(len(edges), bool)
        for poly in self.lakes:
            ctr = poly.mean(0)
            rad = np.hypot(*(poly - ctr).T).max() + 8.0
            for f in np.linspace(0.0, 1.0, 9):
                in_lake |= np.hypot(*(a + f * (b - a) - ctr).T) < rad
        bridge_ok = (cls <= 2) | (hash_uniform(self.seed, 4, np.arange(len(cls))) < 0.3)
        keep = ~in_lake & ((wet > 0) | bridge_ok)
        net = RoadNetwork(nodes, edges[keep], cls[keep], ROAD_CLASS_WIDTH_M[cls[keep]])
        self.net = largest_component(net)

    # --- blocks ------------------------------------------------------------------------------
    def _build_blocks(self) -> None:
        c = self.cfg.city
        nbx, nby = len(self.Xe) - 1, len(self.Ye) - 1
        bi, bj = np.meshgrid(np.arange(nbx), np.arange(nby))
        cx = 0.5 * (np.clip(self.Xe[:-1], -self.half, self.half) +
                    np.clip(self.Xe[1:], -self.half, self.half))[bi]
        cy = 0.5 * (np.clip(self.Ye[:-1], -self.half, self.half) +
                    np.clip(self.Ye[1:], -self.half, self.half))[bj]
        r = np.hypot(cx, cy)
        u = hash_uniform(self.seed, 5, bi, bj)
        periph = np.clip((r - 0.35 * self.size_m) / (0.3 * self.size_m), 0, 1)
        p_park, p_lot = c.park_prob, c.parking_prob
        p_open = c.open_prob + 0.35 * periph
        lu = np.full(bi.shape, BUILDINGS, dtype=np.int64)
        lu[u < p_park + p_lot + p_open + 0.03] = PLAZA
        lu[u < p_park + p_lot + p_open] = OPEN
        lu[u < p_park + p_lot] = PARKING
        lu[u < p_park] = PARK
        w = np.diff(self.Xe)[bi]
        h = np.diff(self.Ye)[bj]
        pw = 14.0 + 18.0 * hash_uniform(self.seed, 6, bi, bj)
        na = np.maximum(1, np.round(w / pw)).astype(np.int64)
        nb = np.maximum(1, np.round(h / pw)).astype(np.int64)
        perim = (lu == BUILDINGS) & (hash_uniform(self.seed, 8, bi, bj) < c.perimeter_prob) & \
            (na >= 3) & (nb >= 3)
        lu[perim] = PERIMETER
        lu[0, :] = lu[-1, :] = lu[:, 0] = lu[:, -1] = OPEN
        self.landuse, self.na, self.nb = lu, na, nb
        self.setback = np.where(hash_uniform(self.seed, 9, bi, bj) < 0.5, 0.0,
                                1.0 + 9.0 * hash_uniform(self.seed, 10, bi, bj))
        hmax = c.min_height_m + (c.max_height_m - c.min_height_m) * np.exp(
            -(r / c.centre_radius_m) ** 2)
        self.block_hmax = hmax * (0.45 + 0.55 * hash_uniform(self.seed, 11, bi, bj))

    def block_of(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Block column/row indices of points (broadcast arrays)."""
        return (np.searchsorted(self.Xe, x, 'right') - 1).clip(0, len(self.Xe) - 2), \
            (np.searchsorted(self.Ye, y, 'right') - 1).clip(0, len(self.Ye) - 2)
