"""
``rewag bench model``: backbone ms/frame, head time at P particles, satellite tiles/s.

For each backbone (random init; timing does not depend on the weights) this measures, as
medians over ``--repeats`` runs after a warm-up, in one process:

* ``ground_base_ms``: one ground frame through the backbone (+ 1x1 reduction);
* ``similarity_ms``: `RewagModel.ground_similarity` for P poses against tiles of a 65,536-tile
  float16 DB (the filter's per-update cost given the frame's base), and per particle;
* ``head_fast_ms`` / ``head_reference_ms``: `ground_head` (exact fast path) vs the
  materialising reference path at the same P, and their ratio;
* ``sat_tiles_per_s``: `embed_satellite` throughput in batches of 32.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch

from rewag_ros.localization.localizer import LocalizerConfig
from rewag_ros.model.backbone import BACKBONES
from rewag_ros.model.weights import build_model

_MINIMA: dict[str, float] = {}


def median_ms(fn, repeats: int, key: str = '') -> float:
    """Median wall time in ms after one warm-up call (the minimum is kept in `_MINIMA`)."""
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    if key:
        _MINIMA[key] = float(np.min(ts) * 1000.0)
    return float(np.median(ts) * 1000.0)


@torch.no_grad()
def bench_backbone(name: str, particles: int = LocalizerConfig.particles, repeats: int = 7,
                   db_tiles: int = 65536) -> dict:
    """Measure one backbone (see module docstring); returns a dict of medians."""
    model = build_model({'backbone': name}, seed=0)
    cfg = model.cfg
    g = torch.Generator().manual_seed(0)
    frame = torch.randn(1, 3, cfg.ground_h, cfg.ground_w, generator=g)
    base = model.ground_base(frame)
    poses = torch.cat([torch.rand(particles, 2, generator=g) * 2 - 1,
                       torch.tensor([[0.6, 0.8]]).expand(particles, 2)], 1)
    db = torch.nn.functional.normalize(torch.randn(db_tiles, cfg.embedding_dim, generator=g),
                                       dim=1).half()
    idx = torch.randint(0, db_tiles, (particles,), generator=g)
    sats = torch.randn(32, 3, cfg.sat_px, cfg.sat_px, generator=g)
    _MINIMA.clear()
    res = {'backbone': name, 'particles': particles,
           'ground_base_ms': median_ms(lambda: model.ground_base(frame), repeats,
                                       'ground_base_ms'),
           'similarity_ms': median_ms(lambda: model.ground_similarity(base, poses, db, idx),
                                      repeats, 'similarity_ms'),
           'head_fast_ms': median_ms(lambda: model.ground_head(base, poses), repeats,
                                     'head_fast_ms'),
           'head_reference_ms': median_ms(lambda: model.ground_head_reference(base, poses),
                                          max(2, repeats // 3), 'head_reference_ms')}
    sat_ms = median_ms(lambda: model.embed_satellite(sats), max(2, repeats // 2), 'sat_ms')
    res['sat_tiles_per_s'] = 32.0 / (sat_ms / 1000.0)
    res['similarity_us_per_particle'] = res['similarity_ms'] * 1000.0 / particles
    res['head_reference_over_fast'] = res['head_reference_ms'] / res['head_fast_ms']
    res['full_network_per_particle_ms_estimate'] = res['ground_base_ms'] * particles
    res['min_ms'] = dict(_MINIMA)    # best of the repeats: less sensitive to other CPU load
    res['load_average_1min'] = os.getloadavg()[0]
    return res


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``rewag bench model``."""
    parser.add_argument('--backbones', nargs='+', default=list(BACKBONES),
                        choices=list(BACKBONES))
    parser.add_argument('--particles', type=int, default=LocalizerConfig.particles,
                        help='particles (default: localizer.particles, %(default)s)')
    parser.add_argument('--repeats', type=int, default=7)
    parser.add_argument('--threads', type=int, default=0, help='torch threads (0 = default)')
    parser.add_argument('--out', default='bench_model.json', help='result JSON path')


def run(ns: argparse.Namespace) -> int:
    """Run the benchmark, print a table of medians and write the JSON result."""
    if ns.threads:
        torch.set_num_threads(ns.threads)
    rows = [bench_backbone(b, ns.particles, ns.repeats) for b in ns.backbones]
    print(f'medians (min) over {ns.repeats} runs, P = {ns.particles}, '
          f'{torch.get_num_threads()} threads, load average {os.getloadavg()[0]:.1f}')
    print(f'{"backbone":20s} {"base ms":>14s} {"sim ms":>14s} {"us/part":>8s} '
          f'{"fast ms":>14s} {"ref ms":>14s} {"ref/fast":>8s} {"tiles/s":>8s}')
    for r in rows:
        mn = r['min_ms']

        def cell(key):
            return f'{r[key]:7.2f} ({mn[key]:5.1f})'  # noqa: B023
        print(f'{r["backbone"]:20s} {cell("ground_base_ms")} {cell("similarity_ms")} '
              f'{r["similarity_us_per_particle"]:8.3f} {cell("head_fast_ms")} '
              f'{cell("head_reference_ms")} {r["head_reference_over_fast"]:8.1f} '
              f'{r["sat_tiles_per_s"]:8.1f}')
    out = Path(ns.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({'results': rows, 'threads': torch.get_num_threads(),
                               'torch': torch.__version__, 'machine': platform.processor() or
                               platform.machine()}, indent=2))
    print(f'wrote {out}')
    return 0
