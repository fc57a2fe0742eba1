"""
``rewag bench filter``: cost of one measurement update at P particles, given base features.

Measured in one run, on one synthetic city-scale tile database (``--grid`` x ``--grid`` tiles of
random unit float16 embeddings, memory-mapped exactly as a built DB; its open time is reported):

* ``fast``: `Localizer.update_with_base` = odometry prediction + particle -> tile/pose bookkeeping
  (vectorised) + ``model.ground_similarity`` (exact fast head, deduplicated tiles) + Gaussian
  measurement model + filter update/resampling. Median over ``--repeats`` updates, for particles
  spread like the paper's initialisation (sigma 900 m) and converged (sigma 20 m).
* ``(a) head per particle``: ``model.ground_head(base, pose_i)`` called once per particle plus the
  cosine with its tile; timed on ``--subset-head`` particles and extrapolated linearly to P.
* ``(b) full network per particle``: ``model.embed_ground(image, pose_i)`` (backbone + head) once
  per particle; timed on ``--subset-full`` particles and extrapolated linearly to P.

The ratios (a)/fast and (b)/fast are printed and written to the JSON result, with whether each
``fast`` update meets the 10 ms target (``meets_target``). The only
approximation in the fast path is the float16 storage of the embeddings (tile deduplication is
exact); its effect on the similarities is measured against the float32 originals.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from rewag_ros.localization.localizer import LocalizerConfig
from rewag_ros.maps.tile_grid import TileGrid


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the benchmark's options."""
    parser.add_argument('--weights', type=Path, default=None,
                        help='model weights (default: the shipped model if present, else a '
                             'random-init network with --backbone)')
    parser.add_argument('--backbone', default='efficientnet_lite0',
                        help='backbone of the random-init network when no weights are used')
    parser.add_argument('--particles', type=int, default=LocalizerConfig.particles,
                        help='particles (default: localizer.particles, %(default)s)')
    parser.add_argument('--grid', type=int, default=256, help='synthetic DB is GRID x GRID tiles')
    parser.add_argument('--repeats', type=int, default=15)
    parser.add_argument('--subset-head', type=int, default=300)
    parser.add_argument('--subset-full', type=int, default=10)
    parser.add_argument('--threads', type=int, default=0, help='torch threads (0: default)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--out', type=Path, default=Path('out/bench_filter.json'))


def _load_model(ns):
    from rewag_ros.base.paths import default_paths
    from rewag_ros.model import ModelConfig, build_model, load_model
    path = ns.weights or default_paths()['model']
    if path.is_file():
        return load_model(path), str(path)
    return build_model(ModelConfig(backbone=ns.backbone), seed=ns.seed), \
        f'random-init {ns.backbone}'


def synthetic_db(out: Path, model, n: int, seed: int = 0):
    """Write an ``n x n`` tile DB of random unit embeddings (for timing only) and open it."""
    from rewag_ros.maps import tile_db
    grid = TileGrid(float(model.cfg.tile_size_m), n, n, 0.0, 0.0)
    d = model.cfg.embedding_dim
    emb = np.lib.format.open_memmap(out / tile_db.EMB_NAME, mode='w+', dtype=np.float16,
                                    shape=(grid.num_tiles, d))
    rng = np.random.default_rng(seed)
    full = np.empty((grid.num_tiles, d), np.float32)
    for s in range(0, grid.num_tiles, 8192):
        e = rng.standard_normal((min(8192, grid.num_tiles - s), d)).astype(np.float32)
        full[s:s + len(e)] = e / np.linalg.norm(e, axis=1, keepdims=True)
        emb[s:s + len(e)] = full[s:s + len(e)].astype(np.float16)
    emb.flush()
    del emb
    identity = model.identity
    tile_db.write_metadata(out, grid, model, identity,
                           {'kind': 'enu_local', 'crs': 'synthetic', 'geo_origin': None},
                           {'type': 'random', 'seed': seed}, {}, np.ones(grid.num_tiles, bool))
    t0 = time.perf_counter()
    db = tile_db.TileDatabase.open(out, model=model, model_identity=identity)
    return db, time.perf_counter() - t0, full


def timed_updates(loc, base, reset, repeats: int) -> list[dict]:
    """``loc.last_timing`` of ``repeats`` updates with ``base``, each after ``reset()``."""
    parts = []
    for k in range(repeats + 1):  # first one is a warm-up
        reset()
        loc.last_timing = {}
        loc.update_with_base(base)
        if k:
            parts.append(dict(loc.last_timing))
    return parts


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times) * 1e3)


def run_benchmark(ns) -> dict:
    """Run the benchmark described in the module docstring; return the result dict."""
    import torch

    from rewag_ros.localization.localizer import Localizer, LocalizerConfig
    if ns.threads:
        torch.set_num_threads(ns.threads)
    model, model_name = _load_model(ns)
    cfg = model.cfg
    rng = np.random.default_rng(ns.seed)
    image = rng.integers(0, 255, (cfg.ground_h, cfg.ground_w, 3), dtype=np.uint8)
    result: dict = {'model': model_name, 'backbone': cfg.backbone, 'variant': cfg.variant,
                    'particles': ns.particles, 'torch_threads': torch.get_num_threads(),
                    'embedding_dim': cfg.embedding_dim}
    with tempfile.TemporaryDirectory() as tmp:
        db, open_s, full = synthetic_db(Path(tmp), model, ns.grid, ns.seed)
        result['db'] = {'tiles': db.num_tiles, 'open_ms': open_s * 1e3,
                        'embeddings_mb': db.embeddings.nbytes / 2 ** 20}
        loc = Localizer(LocalizerConfig(particles=ns.particles, seed=ns.seed,
                                        resample_threshold=1.0), model, db)
        loc.set_heading(0.0, 0.3)
        loc.add_odometry(0.0, 0.0, 0.0, 0.0)
        base = loc.ground_base(image, None)
        result['base_ms'] = _median_ms(lambda: loc.ground_base(image, None),
                                       max(3, ns.repeats // 3))
        centre = np.array(db.bounds[2:]) / 2
        fast = {}
        for name, std in (('spread_900m', 900.0), ('converged_20m', 20.0)):
            def reset(std=std):
                loc.filter.initialize_gaussian(centre, np.eye(2) * std ** 2)
            parts = timed_updates(loc, base, reset, ns.repeats)
            ms = float(np.median([p['update_s'] for p in parts]) * 1e3)
            fast[name] = {'update_ms': ms,
                          'unique_tiles': float(np.median([p['unique_tiles'] for p in parts])),
                          **{k.replace('_s', '_ms'): float(np.median([p[k] for p in parts]) * 1e3)
                             for k in ('predict_s', 'bookkeeping_s', 'similarity_s', 'filter_s')}}
        result['fast'] = fast
        # The one approximation: float16 storage of the tile embeddings (dedup is exact).
        loc.filter.initialize_gaussian(centre, np.eye(2) * 900.0 ** 2)
        poses, ids = loc.poses_and_tiles()
        ok = ids >= 0
        s16 = model.ground_similarity(base, torch.from_numpy(poses[ok]),
                                      torch.from_numpy(np.asarray(db.embeddings)[ids[ok]]
                                                       .astype(np.float32))).numpy()
        s32 = model.ground_similarity(base, torch.from_numpy(poses[ok]),
                                      torch.from_numpy(full[ids[ok]])).numpy()
        result['float16_similarity_error'] = {'max_abs': float(np.max(np.abs(s16 - s32))),
                                              'mean_abs': float(np.mean(np.abs(s16 - s32)))}
        # (a) the head once per particle, (b) the whole ground network once per particle.
        loc.filter.initialize_gaussian(centre, np.eye(2) * 900.0 ** 2)
        poses, ids = loc.poses_and_tiles()
        poses_t = torch.from_numpy(poses)
        emb = torch.from_numpy(np.asarray(db.embeddings[np.clip(ids, 0, None)], np.float32))

        def per_particle(similarity, warmup, k):
            """Time ``similarity(i)`` particle by particle; return a result row."""
            with torch.no_grad():
                for i in range(warmup):
                    float(torch.nn.functional.cosine_similarity(similarity(i), emb[i:i + 1])[0])
                t0 = time.perf_counter()
                for i in range(k):
                    float(torch.nn.functional.cosine_similarity(similarity(i), emb[i:i + 1])[0])
                per = (time.perf_counter() - t0) / k
            return {'measured_particles': k, 'ms_per_particle': per * 1e3,
                    'extrapolated_update_ms': per * ns.particles * 1e3}

        result['head_per_particle'] = per_particle(
            lambda i: model.ground_head(base, poses_t[i:i + 1]), 3, ns.subset_head)
        x = model.prepare_ground(image, None)[None]
        result['full_network_per_particle'] = per_particle(
            lambda i: model.embed_ground(x, poses_t[i:i + 1]), 1, ns.subset_full)
    ref = fast['spread_900m']['update_ms']
    result['ratio_head_per_particle_vs_fast'] = \
        result['head_per_particle']['extrapolated_update_ms'] / ref
    result['ratio_full_network_vs_fast'] = \
        result['full_network_per_particle']['extrapolated_update_ms'] / ref
    result['target_ms'] = 10.0
    result['meets_target'] = {name: bool(v['update_ms'] <= 10.0) for name, v in fast.items()}
    return result


def run(ns: argparse.Namespace) -> int:
    """Run the benchmark, print medians and ratios, write the JSON result."""
    result = run_benchmark(ns)
    f = result['fast']
    print(f'model: {result["model"]} ({result["variant"]}), P = {result["particles"]}, '
          f'torch threads {result["torch_threads"]}')
    print(f'tile DB: {result["db"]["tiles"]} tiles ({result["db"]["embeddings_mb"]:.1f} MB '
          f'float16), mmap open {result["db"]["open_ms"]:.1f} ms')
    print(f'ground_base (once per frame): {result["base_ms"]:.1f} ms')
    for name, v in f.items():
        print(f'update given base [{name}]: median {v["update_ms"]:.1f} ms '
              f'(predict {v["predict_ms"]:.1f}, bookkeeping {v["bookkeeping_ms"]:.1f}, '
              f'similarity {v["similarity_ms"]:.1f}, filter {v["filter_ms"]:.1f}; '
              f'{v["unique_tiles"]:.0f} distinct tiles)')
    a, b = result['head_per_particle'], result['full_network_per_particle']
    print(f'(a) head once per particle: {a["ms_per_particle"]:.3f} ms/particle on '
          f'{a["measured_particles"]} particles -> {a["extrapolated_update_ms"] / 1e3:.1f} s per '
          f'update (extrapolated), ratio {result["ratio_head_per_particle_vs_fast"]:.0f}x')
    print(f'(b) full network per particle: {b["ms_per_particle"]:.2f} ms/particle on '
          f'{b["measured_particles"]} particles -> {b["extrapolated_update_ms"] / 1e3:.1f} s per '
          f'update (extrapolated), ratio {result["ratio_full_network_vs_fast"]:.0f}x')
    fe = result['float16_similarity_error']
    print(f'float16 DB storage vs float32: |delta similarity| max {fe["max_abs"]:.1e}, '
          f'mean {fe["mean_abs"]:.1e}')
    print('target <= 10 ms per update: ' + ', '.join(
        f'{name} {"met" if ok else "NOT met"}' for name, ok in result['meets_target'].items()))
    ns.out.parent.mkdir(parents=True, exist_ok=True)
    ns.out.write_text(json.dumps(result, indent=2))
    print(f'wrote {ns.out}')
    return 0
