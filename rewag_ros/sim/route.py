"""
Random routes along a road network: a random walk with turns, lane offset, rounded corners.

`plan_route(network, length_m, cfg, rng)` walks the road graph (no immediate U-turns except at
dead ends, sharp turns and edges driven before avoided), offsets the centre line to the right
lane, rounds every corner with a quadratic Bezier and lets a kinematic vehicle follow that lane
polyline with pure pursuit (curvature <= 1 / ``min_radius_m``), so the trajectory and its
heading are smooth whatever the graph looks like. The result, sampled every ``resample_m`` of
arc length, is a `Route`. `Route.speed_profile` slows down in curves (lateral-acceleration
limit), `Route.timing` turns that into time.

The network is any object with ``nodes: (N, 2)`` metres (ENU map frame), ``edges: (E, 2)`` int
node indices and optionally ``edge_width_m: (E,)`` (the World's ``road_network()``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rewag_ros.base.errors import ConfigError, ShapeError, SimError
from rewag_ros.base.frames import wrap_angle


@dataclass(frozen=True)
class RouteConfig:
    """How a random route is planned and driven."""

    lane_offset_frac: float = 0.25    # offset of the path right of the centre line, x road width
    turn_radius_m: float = 6.0        # corner rounding radius (less where segments are short)
    straight_weight: float = 2.0      # relative probability of going straight at an intersection
    turn_weight: float = 1.0          # relative probability of each turn at an intersection
    revisit_penalty: float = 0.05     # weight factor for edges driven before
    sharp_turn_penalty: float = 0.05  # weight factor for turns sharper than 135 deg
    speed_mps: float = 8.0            # cruise speed
    min_speed_mps: float = 5.0        # slowest speed in tight corners
    max_lateral_accel_mps2: float = 2.0
    resample_m: float = 0.25          # arc-length spacing of the stored route samples
    lookahead_m: float = 4.0          # pure-pursuit look-ahead along the lane polyline
    min_radius_m: float = 2.5         # tightest turn the vehicle can make

    def __post_init__(self):
        """Reject impossible values with the offending key."""
        if not 0.0 < self.min_speed_mps <= self.speed_mps:
            raise ConfigError(f'route speeds must satisfy 0 < min_speed_mps <= speed_mps, got '
                              f'{self.min_speed_mps}, {self.speed_mps}')
        for name in ('turn_radius_m', 'max_lateral_accel_mps2', 'resample_m', 'lookahead_m',
                     'min_radius_m'):
            if getattr(self, name) <= 0:
                raise ConfigError(f'route {name} must be positive, got {getattr(self, name)}')
        for name in ('lane_offset_frac', 'straight_weight', 'turn_weight', 'revisit_penalty',
                     'sharp_turn_penalty'):
            if getattr(self, name) < 0:
                raise ConfigError(f'route {name} must be >= 0, got {getattr(self, name)}')


@dataclass(frozen=True)
class Route:
    """A smooth route resampled by arc length: ``s (M,)``, ``xy (M, 2)``, ``yaw (M,)`` ENU rad."""

    s: np.ndarray
    xy: np.ndarray
    yaw_unwrapped: np.ndarray
    node_path: np.ndarray  # (K,) node indices of the walk that produced it

    @property
    def length_m(self) -> float:
        """Total arc length in metres."""
        return float(self.s[-1])

    @property
    def yaw(self) -> np.ndarray:
        """Heading as ENU yaw wrapped to [-pi, pi): (M,)."""
        return wrap_angle(self.yaw_unwrapped)

    def at(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Interpolate position ``(K, 2)`` and wrapped yaw ``(K,)`` at arc lengths ``s (K,)``."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length_m)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        yaw = np.interp(s, self.s, self.yaw_unwrapped)
        return np.stack([x, y], axis=-1), wrap_angle(yaw)

    def curvature(self) -> np.ndarray:
        """Signed curvature dyaw/ds (1/m), (M,)."""
        return np.gradient(self.yaw_unwrapped, self.s)

    def speed_profile(self, cfg: RouteConfig) -> np.ndarray:
        """Speed (m/s) at every sample ``(M,)``: cruise, slowed by the lateral-accel limit."""
        kappa = np.abs(self.curvature())
        # Look ahead/behind ~10 m so the car brakes before a corner rather than inside it.
        win = max(1, round(10.0 / max(cfg.resample_m, 1e-6)))
        kernel = np.ones(2 * win + 1)
        kappa = np.convolve(np.pad(kappa, win, mode='edge'), kernel, 'valid') / kernel.size
        v = np.sqrt(cfg.max_lateral_accel_mps2 / np.maximum(kappa, 1e-9))
        return np.clip(v, cfg.min_speed_mps, cfg.speed_mps)

    def timing(self, cfg: RouteConfig) -> tuple[np.ndarray, np.ndarray]:
        """Return ``(t (M,), v (M,))``: time (s, from 0) and speed at every sample."""
        v = self.speed_profile(cfg)
        dt = np.diff(self.s) * 0.5 * (1.0 / v[1:] + 1.0 / v[:-1])
        return np.concatenate([[0.0], np.cumsum(dt)]), v


def _network_arrays(network) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    nodes = np.asarray(network.nodes, dtype=float)
    edges = np.asarray(network.edges, dtype=np.int64)
    if nodes.ndim != 2 or nodes.shape[1] != 2:
        raise ShapeError(f'road network nodes must be (N, 2), got {nodes.shape}')
    if edges.ndim != 2 or edges.shape[1] != 2:
        raise ShapeError(f'road network edges must be (E, 2), got {edges.shape}')
    if len(edges) == 0:
        raise SimError('the road network has no edges; cannot plan a route')
    if edges.min() < 0 or edges.max() >= len(nodes):
        raise ShapeError('road network edges index nodes that do not exist')
    width = getattr(network, 'edge_width_m', None)
    width = np.full(len(edges), 6.0) if width is None else np.asarray(width, dtype=float)
    if width.shape != (len(edges),):
        raise ShapeError(f'edge_width_m must be (E,) = ({len(edges)},), got {width.shape}')
    return nodes, edges, width


def _largest_component(n_nodes: int, adj: list[list[tuple[int, int]]]) -> np.ndarray:
    label = -np.ones(n_nodes, dtype=np.int64)
    best, best_size = -1, 0
    for start in range(n_nodes):
        if label[start] >= 0 or not adj[start]:
            continue
        stack, size = [start], 0
        label[start] = start
        while stack:
            u = stack.pop()
            size += 1
            for v, _ in adj[u]:
                if label[v] < 0:
                    label[v] = start
                    stack.append(v)
        if size > best_size:
            best, best_size = start, size
    return np.flatnonzero(label == best)


def random_walk(network, length_m: float, cfg: RouteConfig,
                rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Walk the road graph randomly for >= ``length_m``: node path (K,), edge path (K-1,)."""
    nodes, edges, _ = _network_arrays(network)
    adj: list[list[tuple[int, int]]] = [[] for _ in range(len(nodes))]
    for e, (a, b) in enumerate(edges):
        if a != b:
            adj[a].append((int(b), e))
            adj[b].append((int(a), e))
    comp = _largest_component(len(nodes), adj)
    if len(comp) < 2:
        raise SimError('the road network has no connected pair of nodes')
    # Start on a random edge of the largest component, in a random direction.
    u = int(rng.choice(comp))
    v, e0 = adj[u][int(rng.integers(len(adj[u])))]
    path, epath = [u, v], [e0]
    driven = {e0}
    total = float(np.linalg.norm(nodes[v] - nodes[u]))
    while total < length_m:
        prev, cur = path[-2], path[-1]
        d_in = nodes[cur] - nodes[prev]
        cands = [(w, e) for w, e in adj[cur] if w != prev] or adj[cur]
        weights = []
        for w, e in cands:
            d_out = nodes[w] - nodes[cur]
            cosang = np.dot(d_in, d_out) / max(np.linalg.norm(d_in) * np.linalg.norm(d_out), 1e-9)
            wt = cfg.straight_weight if cosang > np.cos(np.deg2rad(30.0)) else cfg.turn_weight
            if cosang < np.cos(np.deg2rad(135.0)):
                wt *= cfg.sharp_turn_penalty  # hairpins: only when nothing else is possible
            if e in driven:
                wt *= cfg.revisit_penalty
            weights.append(max(wt, 1e-12))
        p = np.asarray(weights) / np.sum(weights)
        w, e = cands[int(rng.choice(len(cands), p=p))]
        path.append(w)
        epath.append(e)
        driven.add(e)
        total += float(np.linalg.norm(nodes[w] - nodes[cur]))
    return np.asarray(path, dtype=np.int64), np.asarray(epath, dtype=np.int64)


def offset_polyline(points: np.ndarray, offsets: np.ndarray,
                    sharp_deg: float = 120.0) -> np.ndarray:
    """
    Shift a polyline ``(K, 2)`` right by per-segment ``offsets (K-1,)``.

    Turns up to ``sharp_deg`` get a mitre join (intersection of the two offset lines); sharper
    turns (a U-turn at a dead end included) a bevel: two vertices, so the car swings from its
    lane into the next one instead of producing a huge mitre. Offset segments that come out
    reversed (inner side of a turn on a segment shorter than the offset needs) are collapsed,
    so the result never loops back on itself.
    """
    seg = np.diff(points, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    keep = lengths > 1e-6
    points = np.concatenate([points[:1], points[1:][keep]])
    offsets, seg, lengths = np.asarray(offsets, float)[keep], seg[keep], lengths[keep]
    d = seg / lengths[:, None]
    n = len(d)
    if n == 0:
        return points[:1]
    right = np.column_stack([d[:, 1], -d[:, 0]])
    off = offsets.copy()
    # U-turns (dead ends) swing across at least 2 m from the centre line.
    for i in range(1, n):
        if np.dot(d[i - 1], d[i]) < np.cos(np.deg2rad(170.0)):
            off[i - 1] = off[i] = max(off[i - 1], off[i], 2.0)
    a = points[:-1] + off[:, None] * right        # offset segment starts (n, 2)
    b = points[1:] + off[:, None] * right         # offset segment ends (n, 2)
    mitre = np.zeros(n + 1, bool)                 # join at vertex i is a mitre
    for i in range(1, n):
        di, do = d[i - 1], d[i]
        cross = di[0] * do[1] - di[1] * do[0]
        if np.dot(di, do) < np.cos(np.deg2rad(sharp_deg)):
            continue  # bevel
        mitre[i] = True
        if abs(cross) < 1e-9:
            b[i - 1] = a[i] = 0.5 * (b[i - 1] + a[i])
        else:
            q = a[i] - b[i - 1]
            t = (q[0] * do[1] - q[1] * do[0]) / cross
            b[i - 1] = a[i] = b[i - 1] + t * di
    for _ in range(4 * n):  # collapse reversed segments until none is left
        rev = np.flatnonzero(np.einsum('ij,ij->i', b - a, d) <= 1e-9)
        rev = [i for i in rev if not np.allclose(a[i], b[i])]
        if not rev:
            break
        i = rev[0]
        mid = 0.5 * (a[i] + b[i])
        a[i] = b[i] = mid
        if i > 0 and mitre[i]:
            b[i - 1] = mid
        if i + 1 < n and mitre[i + 1]:
            a[i + 1] = mid
    out = [a[0]]
    for i in range(n):
        if not np.allclose(out[-1], a[i]):
            out.append(a[i])
        if not np.allclose(out[-1], b[i]):
            out.append(b[i])
    return np.asarray(out)


def round_corners(points: np.ndarray, radius_m: float, n_arc: int = 12) -> np.ndarray:
    """Replace each interior vertex of ``points (K, 2)`` by a quadratic Bezier (C1 heading)."""
    seg = np.diff(points, axis=0)
    lengths = np.linalg.norm(seg, axis=1)
    keep = lengths > 1e-6
    points = np.concatenate([points[:1], points[1:][keep]])
    seg, lengths = seg[keep], lengths[keep]
    if len(points) < 3:
        return points
    d = seg / lengths[:, None]
    out = [points[:1]]
    u = np.linspace(0.0, 1.0, n_arc)[:, None]
    for i in range(1, len(points) - 1):
        cosang = np.clip(np.dot(d[i - 1], d[i]), -1.0, 1.0)
        theta = np.arccos(cosang)
        t = radius_m * np.tan(0.5 * min(theta, np.deg2rad(170.0)))
        t = min(t, 0.45 * lengths[i - 1], 0.45 * lengths[i])
        if t < 1e-3:
            out.append(points[i:i + 1])
            continue
        p0, p1, p2 = points[i] - t * d[i - 1], points[i], points[i] + t * d[i]
        out.append((1 - u) ** 2 * p0 + 2 * (1 - u) * u * p1 + u ** 2 * p2)
    out.append(points[-1:])
    return np.concatenate(out)


def resample_by_arc_length(points: np.ndarray, step_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample a dense polyline ``(K, 2)`` every ``step_m``: returns (s (M,), xy (M, 2))."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points = points[keep]
    chord = np.concatenate([[0.0], np.cumsum(seg[seg > 1e-9])])
    s = np.arange(0.0, chord[-1], step_m)
    if chord[-1] - s[-1] > 1e-9:
        s = np.concatenate([s, [chord[-1]]])
    xy = np.stack([np.interp(s, chord, points[:, 0]), np.interp(s, chord, points[:, 1])], -1)
    return s, xy


def pursue(path: np.ndarray, length_m: float, step_m: float, lookahead_m: float,
           max_curvature: float) -> tuple[np.ndarray, np.ndarray]:
    """
    Drive a kinematic vehicle along a dense ``path (K, 2)`` with pure pursuit.

    The vehicle moves ``step_m`` per step, steering towards the path point ``lookahead_m``
    ahead of its projection on the path, with curvature limited to ``max_curvature`` (1/m).
    The trajectory is smooth whatever the path looks like (spikes, tiny loops, U-turns):
    the heading changes by at most ``max_curvature * step_m`` per step. Returns positions
    ``(M, 2)`` and unwrapped headings ``(M,)`` for M = ceil(length_m / step_m) + 1 samples
    of exactly ``length_m`` arc length. Raises `SimError` if the path runs out first.
    """
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    s_path = np.concatenate([[0.0], np.cumsum(seg)])
    n_steps = int(np.ceil(length_m / step_m - 1e-9))
    steps = np.full(n_steps, step_m)
    steps[-1] = length_m - step_m * (n_steps - 1)
    window = int(np.ceil(3.0 * lookahead_m / max(np.median(seg), 1e-3))) + 2
    j0 = int(np.searchsorted(s_path, min(1.0, s_path[-1])))  # start along the lane tangent
    heading = float(np.arctan2(*(path[max(j0, 1)] - path[0])[::-1]))
    pos = path[0].astype(float).copy()
    xy = np.empty((n_steps + 1, 2))
    yaw = np.empty(n_steps + 1)
    xy[0], yaw[0] = pos, heading
    proj = 0
    for k, ds in enumerate(steps):
        hi = min(proj + window, len(path))
        d2 = np.sum((path[proj:hi] - pos) ** 2, axis=1)
        proj += int(np.argmin(d2))
        s_target = s_path[proj] + lookahead_m
        if s_target > s_path[-1]:
            raise SimError(f'route path ran out after {k * step_m:.1f} m of {length_m:.1f} m')
        target = np.array([np.interp(s_target, s_path, path[:, 0]),
                           np.interp(s_target, s_path, path[:, 1])])
        rel = target - pos
        alpha = np.arctan2(rel[1], rel[0]) - heading
        kappa = 2.0 * np.sin(alpha) / max(float(np.hypot(*rel)), 1e-6)
        kappa = float(np.clip(kappa, -max_curvature, max_curvature))
        mid = heading + 0.5 * kappa * ds
        pos = pos + ds * np.array([np.cos(mid), np.sin(mid)])
        heading += kappa * ds
        xy[k + 1], yaw[k + 1] = pos, heading
    return xy, yaw


def route_from_polyline(points: np.ndarray, length_m: float, cfg: RouteConfig,
                        node_path: np.ndarray | None = None) -> Route:
    """Round, resample and drive (pure pursuit) a polyline ``(K, 2)`` into a `Route`."""
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2:
        raise ShapeError(f'route polyline must be (K >= 2, 2), got {points.shape}')
    dense = round_corners(points, cfg.turn_radius_m)
    _, path = resample_by_arc_length(dense, cfg.resample_m)
    xy, yaw = pursue(path, length_m, cfg.resample_m, cfg.lookahead_m, 1.0 / cfg.min_radius_m)
    s = np.minimum(np.arange(len(xy)) * cfg.resample_m, length_m)
    nodes = np.zeros(0, dtype=np.int64) if node_path is None else np.asarray(node_path)
    return Route(s=s, xy=xy, yaw_unwrapped=yaw, node_path=nodes)


def plan_route(network, length_m: float, cfg: RouteConfig, rng: np.random.Generator) -> Route:
    """Plan a random route of ``length_m`` metres along ``network`` (module docstring)."""
    if length_m <= 0:
        raise SimError(f'route length must be positive, got {length_m}')
    nodes, _, width = _network_arrays(network)
    # Over-walk: pure pursuit cuts corners, so the driven path is shorter than the walk.
    margin = 100.0 + 0.1 * length_m
    path, epath = random_walk(network, length_m + margin, cfg, rng)
    points = offset_polyline(nodes[path], cfg.lane_offset_frac * width[epath])
    return route_from_polyline(points, length_m, cfg, node_path=path)
