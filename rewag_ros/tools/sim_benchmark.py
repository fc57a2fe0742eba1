"""
``rewag bench sim``: ground-frame, panorama, satellite-tile and chunk rates on ONE core.

The process is pinned to a single CPU (``sched_setaffinity``) and torch (if loaded) to one
thread. Reported: median milliseconds per item, rates, and the ratio of each rate to its target
(>= 20 ground frames/s, >= 50 satellite tiles/s at default resolution). "warm" = chunks already
rasterised (steady state of a drive / tile DB build), "cold" = including chunk rasterisation.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

GROUND_TARGET_FPS = 20.0
SAT_TARGET_TPS = 50.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``rewag bench sim``."""
    parser.add_argument('--seed', type=int, default=0, help='world seed')
    parser.add_argument('--size-km', type=float, default=1.0, help='procedural world side')
    parser.add_argument('--frames', type=int, default=60, help='ground frames per pass')
    parser.add_argument('--tiles', type=int, default=100, help='satellite tiles per pass')
    parser.add_argument('--panos', type=int, default=20, help='panoramas per pass')
    parser.add_argument('--out', default='bench_sim.json', help='JSON result file')
    parser.add_argument('--all-cores', action='store_true', help='do not pin to one core')
    parser.add_argument('--ambiguity', action='store_true',
                        help='also measure naive single-frame retrieval over all tiles')
    parser.add_argument('--ambiguity-km', type=float, default=2.0, help='world side for it')
    parser.add_argument('--queries', type=int, default=200, help='ground frames for it')


def pin_one_core() -> int | None:
    """Pin this process to one CPU and torch to one thread; return the CPU id."""
    cpu = None
    if hasattr(os, 'sched_setaffinity'):
        cpu = max(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
    if 'torch' in sys.modules:
        sys.modules['torch'].set_num_threads(1)
    return cpu


def _timed(fn, items) -> np.ndarray:
    out = []
    for it in items:
        t = time.perf_counter()
        fn(*it)
        out.append(time.perf_counter() - t)
    return np.array(out) * 1000.0


def _route_poses(world, n: int, spacing: float, rng) -> list[tuple[float, float, float]]:
    """Poses every ``spacing`` m along a random walk over the road graph."""
    net = world.road_network()
    nbrs = [[] for _ in range(len(net.nodes))]
    for a, b in net.edges:
        nbrs[a].append(b), nbrs[b].append(a)
    xmin, ymin, xmax, ymax = world.bounds
    node = int(rng.integers(len(net.nodes)))
    prev, poses, carry = -1, [], 0.0
    while len(poses) < n:
        choices = [m for m in nbrs[node] if m != prev] or nbrs[node]
        nxt = int(rng.choice(choices))
        a, b = net.nodes[node], net.nodes[nxt]
        seg = float(np.hypot(*(b - a)))
        yaw = float(np.arctan2(b[1] - a[1], b[0] - a[0]))
        s = carry
        while s < seg and len(poses) < n:
            p = a + (b - a) * (s / seg)
            if xmin < p[0] < xmax and ymin < p[1] < ymax:
                poses.append((float(p[0]), float(p[1]), yaw))
            s += spacing
        carry = s - seg
        prev, node = node, nxt
    return poses


def run(ns: argparse.Namespace) -> int:
    """Run the simulator benchmark and write the JSON result."""
    from rewag_ros.sim.config import panorama_camera
    from rewag_ros.sim.world import World
    cpu = None if ns.all_cores else pin_one_core()
    rng = np.random.default_rng(ns.seed)
    t0 = time.perf_counter()
    world = World.procedural(seed=ns.seed, size_km=ns.size_km)
    t_world = time.perf_counter() - t0
    poses = _route_poses(world, ns.frames, 10.0, rng)
    cold_g = _timed(world.render_ground, poses)
    warm_g = _timed(world.render_ground, poses)
    pano = panorama_camera()
    pano_items = [(x, y, pano) for x, y, _ in poses[:ns.panos]]
    warm_p = _timed(world.render_panorama, pano_items)
    xmin, ymin, xmax, ymax = world.bounds
    s, k = 60.0, int(np.ceil(np.sqrt(ns.tiles)))
    cx0, cy0 = 0.5 * (xmin + xmax) - 0.5 * k * 30.0, 0.5 * (ymin + ymax) - 0.5 * k * 30.0
    tiles = [(cx0 + i * 30.0 - s / 2, cy0 + j * 30.0 - s / 2, cx0 + i * 30.0 + s / 2,
              cy0 + j * 30.0 + s / 2, 256) for j in range(k) for i in range(k)][:ns.tiles]
    fresh = World.procedural(seed=ns.seed, size_km=ns.size_km)
    cold_s = _timed(fresh.render_satellite, tiles)
    warm_s = _timed(fresh.render_satellite, tiles)
    chunk = world.pool.chunk_m
    src = world.source
    chunks = _timed(lambda x, y: src.rasterize(x, y, world.pool.n, world.pool.mpp),
                    [(i * chunk, j * chunk) for i in range(-2, 2) for j in range(-2, 1)])
    med = {'ground_warm_ms': float(np.median(warm_g)), 'ground_cold_ms': float(np.median(cold_g)),
           'ground_cold_mean_ms': float(np.mean(cold_g)),
           'panorama_warm_ms': float(np.median(warm_p)),
           'satellite_warm_ms': float(np.median(warm_s)),
           'satellite_cold_ms': float(np.median(cold_s)),
           'satellite_cold_mean_ms': float(np.mean(cold_s)),
           'chunk_rasterize_ms': float(np.median(chunks))}
    rates = {'ground_fps_warm': 1000.0 / med['ground_warm_ms'],
             'ground_fps_drive': 1000.0 / med['ground_cold_mean_ms'],
             'panorama_per_s': 1000.0 / med['panorama_warm_ms'],
             'satellite_tiles_per_s_warm': 1000.0 / med['satellite_warm_ms'],
             'satellite_tiles_per_s_cold': 1000.0 / med['satellite_cold_mean_ms']}
    ratios = {'ground_warm_vs_target': rates['ground_fps_warm'] / GROUND_TARGET_FPS,
              'ground_drive_vs_target': rates['ground_fps_drive'] / GROUND_TARGET_FPS,
              'satellite_warm_vs_target': rates['satellite_tiles_per_s_warm'] / SAT_TARGET_TPS,
              'satellite_cold_vs_target': rates['satellite_tiles_per_s_cold'] / SAT_TARGET_TPS,
              'panorama_vs_ground_time': med['panorama_warm_ms'] / med['ground_warm_ms']}
    result = {'bench': 'sim', 'cpu_pinned': cpu, 'seed': ns.seed, 'size_km': ns.size_km,
              'ground_px': [world.camera_cfg.width, world.camera_cfg.height],
              'panorama_px': [pano.width, pano.height], 'satellite_px': 256, 'tile_m': s,
              'world_build_s': t_world, 'median_ms': med, 'rates': rates, 'ratios': ratios,
              'counts': {'frames': len(poses), 'panoramas': len(pano_items),
                         'tiles': len(tiles)}}
    print(f'rewag bench sim: one core (cpu {cpu}), {ns.size_km} km world seed {ns.seed}, '
          f'built in {t_world:.2f} s')
    for k_, v in med.items():
        print(f'  {k_:26s} {v:8.2f} ms (median)' if 'mean' not in k_ else
              f'  {k_:26s} {v:8.2f} ms (mean)')
    for k_, v in rates.items():
        print(f'  {k_:26s} {v:8.1f} /s')
    for k_, v in ratios.items():
        print(f'  {k_:26s} {v:8.2f}')
    out = Path(ns.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if ns.ambiguity:
        from rewag_ros.sim.ambiguity import measure_ambiguity, write_report
        amb = measure_ambiguity(World.procedural(seed=ns.seed, size_km=ns.ambiguity_km),
                                queries=ns.queries, seed=ns.seed)
        png = write_report(amb, out.parent / (out.stem + '_ambiguity'))
        result['ambiguity'] = {k: ({kk: vv for kk, vv in v.items() if kk != 'ranks'}
                                   if isinstance(v, dict) else v) for k, v in amb.items()}
        print(f'  ambiguity: {amb["tiles"]} tiles, chance R@1 {amb["chance_recall_at_1"]:.4f}')
        for name in ('histogram', 'polar', 'polar_centred'):
            r = amb[name]
            print(f'    {name:14s} R@1 {r["recall_at_1"]:.3f}  R@5 {r["recall_at_5"]:.3f}  '
                  f'R@1% {r["recall_at_1pct"]:.3f}  median rank {r["median_rank"]:.0f}')
        print(f'  plot: {png}')
    out.write_text(json.dumps(result, indent=2))
    print(f'result: {out}')
    return 0
