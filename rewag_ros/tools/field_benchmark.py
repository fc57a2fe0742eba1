"""
``rewag bench field``: cost of scoring P particles with a tabulated warp field.

Measured in one run, on one synthetic aerial (``--area-m`` square of smoothed noise at the
field's ``aerial_mpp``; timing does not depend on the picture or the weights):

* ``table_build_s``: `FieldTable` of the whole aerial (frozen Lite0 taps, the MLP per cell and
  the norm grid), once per map, before runtime;
* ``ground_ms``: the frame's projected ground columns (Lite0 on the camera crop), once per frame;
* ``scores_ms``: `FieldTable.scores` for P particles, the per-update cost given the frame's
  ground columns, for particles in a 240 m x 180 m box (the area of 12 tiles of 60 m), a
  Gaussian cloud of sigma 20 m (converged), and uniform over the whole aerial (a global
  search: scored by gathering each pose's ray points once the window would cost more,
  `rewag_ros.model.field_points`; ``uniform_whole_aerial_window_only`` the same cloud
  through the window product); their headings are the filter's, one compass bearing with
  1 % of a turn of noise;
* ``update_ms``: a whole `Localizer` update given the frame's ground columns (prediction,
  the field map's scores, weighting and resampling every time) for the 12-tile box and the
  converged cloud, on a synthetic tile DB of the aerial's area with this table as its field
  map, and its parts (``predict``, ``similarity``, ``filter``);
* ``mode_check_ms``: the `ModeCheck` of that update (`rewag_ros.localization.mode_check`),
  given the frame's camera crop: ``4_places`` for a cloud of four places in four cells
  (the imagery warped at each, one batched teacher pass on the four warps, the crop's
  columns kept from the frame path, the log-likelihoods), ``4_places_crop_undescribed`` the
  same with the crop described again in that pass, and ``converged`` (the cells found, one
  holds the weight: no pass);
* ``exact_ms_estimate``: `WarpField.columns` (the MLP on all ray points of every pose) timed on
  ``--subset`` poses and extrapolated linearly to P.

With ``--db DB`` it times the field map stored in a database instead (memory-mapped, as the
filter reads it): ``load_s``, and ``scores_ms`` of P particles uniform over the whole map, in a
Gaussian of sigma 900 m (the paper's offset start) and of sigma 20 m around its centre, with
the path the table picks and, once each, through the window product only.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import time
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from rewag_ros.base.config import to_dict
from rewag_ros.localization.localizer import LocalizerConfig
from rewag_ros.model import field_points
from rewag_ros.model.field_table import STORAGE, FieldTable, FieldTableConfig
from rewag_ros.model.warp_field import WarpField, WarpFieldConfig, load_field
from rewag_ros.tools.model_benchmark import median_ms


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the benchmark's options."""
    parser.add_argument('--weights', type=Path, default=None,
                        help='warp field (`rewag warp-field train`; default: a random-init '
                             'colour field with 112 dims)')
    parser.add_argument('--particles', type=int, default=LocalizerConfig.particles,
                        help='particles (default: localizer.particles, %(default)s)')
    parser.add_argument('--area-m', type=float, default=1000.0,
                        help='side of the synthetic aerial (m)')
    parser.add_argument('--rows', type=int, default=FieldTableConfig.rows,
                        help='ray points per view column and pose')
    parser.add_argument('--storage', choices=list(STORAGE), default=FieldTableConfig.storage,
                        help='type of the stored per-cell field (default: %(default)s)')
    parser.add_argument('--basis-dims', type=int, default=FieldTableConfig.basis_dims,
                        help='FieldTableConfig.basis_dims of the table (0: every dim)')
    parser.add_argument('--db', type=Path, default=None,
                        help='time the field map stored in this database (`rewag db field`) '
                             'instead: opening it, and scores of clouds over its whole area, '
                             'each way')
    parser.add_argument('--repeats', type=int, default=11)
    parser.add_argument('--subset', type=int, default=300,
                        help='poses the exact field is timed on')
    parser.add_argument('--threads', type=int, default=1, help='torch threads (0: default)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--out', type=Path, default=Path('out/bench_field.json'))


def _aerial(side: int, color: bool, rng: np.random.Generator) -> np.ndarray:
    import cv2
    img = rng.integers(0, 255, (side, side, 3) if color else (side, side)).astype(np.uint8)
    return cv2.GaussianBlur(img, (0, 0), 4)


def run_benchmark(ns) -> dict:
    """Measure (module docstring); returns the result dict."""
    if ns.threads:
        torch.set_num_threads(ns.threads)
    rng = np.random.default_rng(ns.seed)
    torch.manual_seed(ns.seed)
    field = (load_field(ns.weights) if ns.weights else
             WarpField(WarpFieldConfig(color=True, dims=112)).eval())
    cfg = field.cfg
    side = round(ns.area_m / cfg.aerial_mpp) // 16 * 16
    image = _aerial(side, cfg.color, rng)
    t = time.perf_counter()
    table = FieldTable(field, image, FieldTableConfig(rows=ns.rows, storage=ns.storage,
                                                      basis_dims=ns.basis_dims))
    build_s = time.perf_counter() - t
    v = cfg.view
    frame = rng.integers(0, 255, (1, v.height_px, v.width_px, 3)).astype(np.uint8)
    with torch.no_grad():
        ground_ms = median_ms(lambda: field.project(field.teacher_columns(frame)),
                              max(3, ns.repeats // 2))
        g = field.project(field.teacher_columns(frame))[0]               # (C, D)
    half = side * cfg.aerial_mpp / 2 - 40.0                              # rays stay inside
    p = ns.particles
    heading = rng.uniform(0, 2 * math.pi) + rng.normal(0, 0.01 * 2 * math.pi, p)
    clouds = {'12_tiles_240x180m': np.c_[rng.uniform(-120, 120, p), rng.uniform(-90, 90, p)],
              'converged_sigma_20m': rng.normal(0, 20, (p, 2)),
              'uniform_whole_aerial': rng.uniform(-half, half, (p, 2))}
    res = {'weights': str(ns.weights or 'random-init colour field, 112 dims'),
           'particles': p, 'area_m': side * cfg.aerial_mpp, 'rows': ns.rows,
           'dims': cfg.dims, 'columns': cfg.columns, 'table_build_s': build_s,
           'table_mb': (table.z.numel() * table.z.element_size()
                        + table.norms.numel() * table.norms.element_size()) / 1e6,
           'table': to_dict(table.cfg),
           'ground_ms': ground_ms, 'scores_ms': {}}
    for name, xy in tqdm(clouds.items(), desc='clouds'):
        poses = np.c_[xy, heading].astype(np.float32)
        res['scores_ms'][name] = median_ms(lambda: table.scores(g, poses),  # noqa: B023
                                           ns.repeats)
    # the spread cloud again with the per-frame window product only (no per-pose gathers)
    poses = np.c_[clouds['uniform_whole_aerial'], heading].astype(np.float32)
    with field_points.window_only():
        res['scores_ms']['uniform_whole_aerial_window_only'] = median_ms(
            lambda: table.scores(g, poses), ns.repeats)
    res['update_ms'] = _updates(field, table, image, g, frame, clouds, heading, ns)
    res['mode_check_ms'] = res['update_ms'].pop('mode_check_ms')
    sub = torch.from_numpy(np.c_[clouds['converged_sigma_20m'][:ns.subset],
                                 heading[:ns.subset]].astype(np.float32))
    with torch.no_grad():
        taps, padded = field.frozen(image[:512, :512])
        taps = field.encode(taps)
        sub[:, :2] = sub[:, :2].clamp(-40, 40)
        exact = median_ms(lambda: field.columns(taps, padded, 512, sub[:, 0], sub[:, 1],
                                                sub[:, 2]), 3)
    res['exact_ms_estimate'] = exact * p / len(sub)
    res['threads'] = torch.get_num_threads()
    res['load_average_1min'] = os.getloadavg()[0]
    return res


def _updates(field, table, image, g, frame, clouds, heading, ns) -> dict:
    """Median Localizer update parts (ms) through a field map, per cloud (module docstring)."""
    import tempfile

    from rewag_ros.localization.localizer import Localizer
    from rewag_ros.maps.field_map import FieldMap
    from rewag_ros.model import ModelConfig, build_model
    from rewag_ros.model.field_ground import FieldGround
    from rewag_ros.tools.filter_benchmark import synthetic_db, timed_updates
    net = build_model(ModelConfig(backbone='tiny'), seed=ns.seed)   # only the DB's grid
    n = int(table.side * field.cfg.aerial_mpp // net.cfg.tile_size_m)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        db, _, _ = synthetic_db(Path(tmp), net, n, ns.seed)
        ground = FieldGround(field, db.tile_size_m)
        centre = np.array(db.bounds[2:]) / 2
        rgb = image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2)
        fmap = FieldMap(table, centre, db.bounds, ground.identity, rgb)
        loc = Localizer(LocalizerConfig(particles=ns.particles, seed=ns.seed,
                                        resample_threshold=1.0), ground, db, field_map=fmap)
        loc.add_odometry(0.0, 0.0, 0.0, 0.0)
        yaw = math.pi / 2 - heading                                      # compass -> ENU
        for name in ('12_tiles_240x180m', 'converged_sigma_20m'):
            def reset(xy=centre + clouds[name]):
                loc.set_heading(0.0, float(yaw[0]))
                loc.filter.xy[:] = xy
                loc.filter.yaw[:] = yaw
                loc.filter.log_w[:] = -math.log(ns.particles)
            parts = timed_updates(loc, g[None], reset, ns.repeats)
            out[name] = {key.replace('_s', ''): float(np.median([p[key] for p in parts]) * 1e3)
                         for key in ('update_s', 'predict_s', 'similarity_s', 'filter_s')}
        out['mode_check_ms'] = _mode_check(loc.mode_check, centre, clouds, yaw, frame, ns)
    return out


def _mode_check(check, centre, clouds, yaw, frame, ns) -> dict:
    """Median `ModeCheck.log_likelihood` (ms): four places, and a converged cloud."""
    p = ns.particles
    centre = (np.floor(centre / check.cell_m) + 0.5) * check.cell_m       # a cell's centre
    # four places 120 m apart (four cells), equal weight: a check of all four
    places = centre + np.array([[-180.0, -60.0], [-60.0, 60.0], [60.0, -60.0], [180.0, 60.0]])
    xy = places[np.arange(p) % 4] + clouds['converged_sigma_20m'] / 4
    flat = np.zeros(p)
    view = frame[0]
    one = centre + clouds['converged_sigma_20m'] / 8
    k = max(3, ns.repeats // 2)
    other = np.ascontiguousarray(view[::-1])     # the last frame described is not this crop
    check.ground.ground_base(other[None])
    cold = median_ms(lambda: check.log_likelihood(view, xy, yaw, flat), k)
    check.ground.ground_base(view[None])         # as in an update: the frame path first
    return {'4_places': median_ms(lambda: check.log_likelihood(view, xy, yaw, flat), k),
            '4_places_crop_undescribed': cold,
            'converged': median_ms(lambda: check.log_likelihood(view, one, yaw, flat),
                                   ns.repeats)}


def stored_map(ns) -> dict:
    """Open ``ns.db``'s field map; median scores (ms) of clouds over it, each scoring path."""
    from rewag_ros.maps.field_map import FieldMap
    if ns.threads:
        torch.set_num_threads(ns.threads)
    t = time.perf_counter()
    fmap = FieldMap.load(ns.db)
    res = {'db': str(ns.db), 'load_s': time.perf_counter() - t, 'particles': ns.particles,
           'cells': list(fmap.table.z.shape), 'dtype': str(fmap.table.z.dtype).split('.')[-1],
           'threads': torch.get_num_threads(), 'load_average_1min': os.getloadavg()[0],
           'scores_ms': {}}
    rng = np.random.default_rng(ns.seed)
    xmin, ymin, xmax, ymax = fmap.bounds
    p, fc = ns.particles, fmap.table.field_cfg
    yaw = rng.uniform(0, 2 * math.pi) + rng.normal(0, 0.01 * 2 * math.pi, p)
    g = torch.from_numpy(rng.normal(size=(fc.columns, fc.dims)).astype(np.float32))
    centre = np.array([(xmin + xmax) / 2, (ymin + ymax) / 2])
    clouds = {'uniform_whole_map': np.c_[rng.uniform(xmin, xmax, p), rng.uniform(ymin, ymax, p)],
              'sigma_900m': centre + rng.normal(0, 900, (p, 2)),
              'converged_sigma_20m': centre + rng.normal(0, 20, (p, 2))}
    for name, xy in clouds.items():
        res['scores_ms'][name] = median_ms(lambda: fmap.similarity(g, xy, yaw),  # noqa: B023
                                           ns.repeats)
    with field_points.window_only():    # one call each, no warm-up: over a city it takes seconds
        for name in ('uniform_whole_map', 'sigma_900m'):
            t = time.perf_counter()
            fmap.similarity(g, clouds[name], yaw)
            res['scores_ms'][name + '_window_only'] = (time.perf_counter() - t) * 1e3
    return res


def run(ns: argparse.Namespace) -> int:
    """Run the benchmark, print the medians and write the JSON result."""
    if ns.db is not None:
        res = stored_map(ns)
        print(f'field map of {res["db"]}: {res["cells"]} {res["dtype"]}, opened in '
              f'{res["load_s"]:.2f} s; P = {res["particles"]}, {res["threads"]} threads, '
              f'load average {res["load_average_1min"]:.1f}')
        for name, ms in res['scores_ms'].items():
            print(f'  scores, {name:32s} {ms:10.2f} ms (median)')
        return _write(res, ns.out)
    res = run_benchmark(ns)
    print(f'field table, P = {res["particles"]}, {res["rows"]} rows x {res["columns"]} '
          f'columns, {res["dims"]} dims (stored on {res["table"]["basis_dims"] or "all"}), '
          f'{res["threads"]} threads, load average '
          f'{res["load_average_1min"]:.1f}')
    print(f'  table of {res["area_m"]:.0f} m square: {res["table_build_s"]:.1f} s, '
          f'{res["table_mb"]:.0f} MB; ground columns {res["ground_ms"]:.1f} ms per frame')
    for name, ms in res['scores_ms'].items():
        print(f'  scores, {name:24s} {ms:8.2f} ms (median)')
    for name, parts in res['update_ms'].items():
        print(f'  localizer update, {name:16s} {parts["update"]:8.2f} ms (median; predict '
              f'{parts["predict"]:.2f}, similarity {parts["similarity"]:.2f}, filter '
              f'{parts["filter"]:.2f})')
    mc = res['mode_check_ms']
    print(f'  mode check, 4 places {mc["4_places"]:8.2f} ms (crop described again: '
          f'{mc["4_places_crop_undescribed"]:.2f} ms), converged {mc["converged"]:.2f} ms '
          f'(median)')
    print(f'  exact field (MLP on every ray point), extrapolated: '
          f'{res["exact_ms_estimate"]:.0f} ms')
    return _write(res, ns.out)


def _write(res: dict, out) -> int:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    res['torch'] = torch.__version__
    res['machine'] = platform.processor() or platform.machine()
    out.write_text(json.dumps(res, indent=2))
    print(f'wrote {out}')
    return 0
