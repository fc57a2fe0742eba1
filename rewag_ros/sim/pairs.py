"""
VIGOR-layout training pairs from a world: north-aligned panoramas + half-stride satellite tiles.

Tiles of ``tile_size_m`` lie on a half-tile stride grid over the world, so the central quarters
(``s/2`` squares) of the tiles partition the plane: a panorama's *positive* tile is the one whose
central quarter holds it, and the three other tiles that contain it are its semi-positives (as in
VIGOR). Only the tiles that some panorama references are rendered (a city has far more).
Panoramas are at random road positions (``on_road_fraction``) and random free ground elsewhere.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from rewag_ros.base.config import replace, to_dict
from rewag_ros.base.errors import SimError
from rewag_ros.io.image_file import write_rgb
from rewag_ros.io.vigor import (
    DatasetInfo,
    PairLabel,
    offset_m_to_delta_px,
    pano_name,
    satellite_name,
    write_split,
)
from rewag_ros.sim import materials as M
from rewag_ros.sim.config import PairsConfig
from rewag_ros.sim.world import World


def tile_centres_for(points: np.ndarray, bounds, tile_size_m: float) -> tuple[np.ndarray, ...]:
    """
    Half-stride grid tiles holding each point ``(P, 2)``.

    Returns (tile indices ``(P, 4, 2)`` with the positive first, tile centres ``(P, 4, 2)``).
    Tile ``(i, j)`` is centred at ``(xmin + s/2 + i*s/2, ymin + s/2 + j*s/2)``.
    """
    xmin, ymin = bounds[0], bounds[1]
    s, h = tile_size_m, 0.5 * tile_size_m
    g = (np.asarray(points, float) - (xmin + h, ymin + h)) / h     # grid units
    nearest = np.round(g).astype(np.int64)                          # positive: central quarter
    other = np.where(g >= nearest, nearest + 1, nearest - 1)        # second-nearest per axis
    ij = np.stack([nearest,
                   np.stack([other[:, 0], nearest[:, 1]], 1),
                   np.stack([nearest[:, 0], other[:, 1]], 1),
                   other], 1)
    centres = (xmin + h, ymin + h) + ij * h
    assert np.all(np.abs(points[:, None] - centres) <= s / 2 + 1e-6)
    return ij, centres


def _free(world: World, p: np.ndarray) -> np.ndarray:
    """Bool ``(P,)``: a camera can stand there (not inside a building/car/tree, not on water)."""
    if not len(p):
        return np.zeros(0, bool)
    h, mat = world.surface(p)
    return (h < 0.2) & (mat != M.WATER)


def sample_positions(world: World, cfg: PairsConfig, rng: np.random.Generator) -> np.ndarray:
    """``cfg.count`` camera positions ``(N, 2)``: on roads (mostly) and on free ground."""
    xmin, ymin, xmax, ymax = world.bounds
    m = max(cfg.margin_m, 0.5 * cfg.tile_size_m)
    lo, hi = np.array([xmin + m, ymin + m]), np.array([xmax - m, ymax - m])
    if cfg.region is not None:                       # e.g. a dense patch of a city-scale world
        lo = np.maximum(lo, cfg.region[:2])
        hi = np.minimum(hi, cfg.region[2:])
    if np.any(hi <= lo):
        raise SimError(f'world {world.bounds} (region {cfg.region}) is too small for '
                       f'{cfg.tile_size_m} m tiles')
    net = world.road_network()
    a, b = net.segments()
    n_road = round(cfg.count * cfg.on_road_fraction)
    out = []
    for _ in range(50):                                 # rejection rounds
        need_road = n_road - sum(len(p) for p, r in out if r)
        need_off = cfg.count - n_road - sum(len(p) for p, r in out if not r)
        if need_road <= 0 and need_off <= 0:
            break
        if need_road > 0:
            length = net.edge_length_m()
            e = rng.choice(net.num_edges, 2 * need_road + 8, p=length / length.sum())
            t = rng.uniform(0.0, 1.0, len(e))[:, None]
            d = (b[e] - a[e]) / np.maximum(length[e], 1e-9)[:, None]
            lat = rng.uniform(-0.4, 0.4, len(e))[:, None] * net.edge_width_m[e][:, None]
            p = a[e] + t * (b[e] - a[e]) + lat * np.stack([-d[:, 1], d[:, 0]], 1)
            p = p[np.all((p >= lo) & (p <= hi), axis=1)]
            out.append((p[_free(world, p)][:need_road], True))
        if need_off > 0:
            p = rng.uniform(lo, hi, (3 * need_off + 8, 2))
            out.append((p[_free(world, p)][:need_off], False))
    pts = np.concatenate([p for p, _ in out] or [np.zeros((0, 2))])
    if len(pts) < cfg.count:
        raise SimError(f'found only {len(pts)} free camera positions for {cfg.count} panoramas')
    return pts[rng.permutation(len(pts))[:cfg.count]]


def _serpentine(points: np.ndarray, band_m: float = 150.0) -> np.ndarray:
    """Order points along boustrophedon bands (chunk-cache friendly rendering order)."""
    band = np.floor(points[:, 1] / band_m).astype(np.int64)
    x = np.where(band % 2 == 0, points[:, 0], -points[:, 0])
    return np.lexsort((x, band))


def default_city(world: World) -> str:
    """City name of a world: ``Sim<seed>`` (procedural) or ``Osm<file stem>``."""
    if world.cfg.kind == 'osm' and world.cfg.osm_file:
        stem = Path(world.cfg.osm_file).name.split('.')[0]
        return 'Osm' + ''.join(ch for ch in stem if ch.isalnum())
    return f'Sim{world.cfg.seed}'


def write_splits(split_dir: Path, labels: list[PairLabel], test: np.ndarray,
                 sat_names: list[str]) -> None:
    """Write a city's same-area train / test splits (``test: (N,)`` bool), all, tile list."""
    write_split(split_dir / 'same_area_balanced_train.txt',
                [lb for lb, is_t in zip(labels, test) if not is_t])
    write_split(split_dir / 'same_area_balanced_test.txt',
                [lb for lb, is_t in zip(labels, test) if is_t])
    write_split(split_dir / 'pano_label_balanced.txt', labels)
    (split_dir / 'satellite_list.txt').write_text(''.join(n + '\n' for n in sat_names))


def write_pairs(world: World, cfg: PairsConfig, out: str | Path,
                world_dir: str | Path | None = None) -> Path:
    """Write panoramas, tiles, split files and ``rewag_dataset.yaml`` under ``out``."""
    out = Path(out)
    city = cfg.city or default_city(world)
    if not city.isalnum():
        raise SimError(f'city name {city!r} must be alphanumeric (it is a directory name)')
    rng = np.random.default_rng(cfg.seed)
    cam = replace(cfg.camera, model='equirect', width=cfg.pano_width, height=cfg.pano_height)
    pano_dir, sat_dir = out / city / 'panorama', out / city / 'satellite'
    split_dir = out / 'splits' / city
    for d in (pano_dir, sat_dir, split_dir):
        d.mkdir(parents=True, exist_ok=True)
    pts = sample_positions(world, cfg, rng)
    ij, centres = tile_centres_for(pts, world.bounds, cfg.tile_size_m)
    ltp = world.ltp
    lat, lon, _ = ltp.to_geodetic(pts[:, 0], pts[:, 1])
    uniq, inv = np.unique(ij.reshape(-1, 2), axis=0, return_inverse=True)
    inv = inv.reshape(-1, 4)
    h = 0.5 * cfg.tile_size_m
    tile_c = (world.bounds[0] + h, world.bounds[1] + h) + uniq * h
    tlat, tlon, _ = ltp.to_geodetic(tile_c[:, 0], tile_c[:, 1])
    sat_names = [satellite_name(a, b) for a, b in zip(tlat, tlon)]
    if len(set(sat_names)) != len(sat_names):
        raise SimError('two tiles got the same lat/lon name; use a larger tile size')
    mpp = cfg.tile_size_m / cfg.sat_px
    names, labels = [], []
    for k in range(len(pts)):
        name = pano_name(f'{city}{k:06d}', lat[k], lon[k])
        delta = offset_m_to_delta_px(pts[k][None] - centres[k], mpp)
        names.append(name)
        labels.append(PairLabel(name, tuple(sat_names[t] for t in inv[k]), delta))
    for k in tqdm(_serpentine(pts), desc=f'panoramas {city}', unit='pano'):
        img = world.render_panorama(pts[k, 0], pts[k, 1], cam, key=k)
        write_rgb(pano_dir / names[k], img, 'panorama', cfg.jpeg_quality, SimError)
    for t in tqdm(_serpentine(tile_c), desc=f'tiles {city}', unit='tile'):
        x, y = tile_c[t]
        img = world.render_satellite(x - h, y - h, x + h, y + h, cfg.sat_px, cfg.satellite)
        write_rgb(sat_dir / sat_names[t], img, 'satellite tile', error=SimError)
    test = rng.uniform(size=len(labels)) < cfg.test_fraction
    write_splits(split_dir, labels, test, sat_names)
    extra = {'pairs_config': to_dict(cfg), 'world_config': to_dict(world.cfg),
             'world_dir': str(world_dir) if world_dir else None,
             'geo_origin': list(world.geo_origin), 'world_bounds': list(world.bounds),
             'tile_size_m': cfg.tile_size_m, 'tile_stride_m': h,
             'panorama': {'width': cam.width, 'height': cam.height, 'north': 'centre column',
                          'camera_height_m': cam.height_m},
             'counts': {'panoramas': len(labels), 'satellite': len(sat_names),
                        'train': int((~test).sum()), 'test': int(test.sum())}}
    DatasetInfo({city: mpp}, {city: cfg.sat_px}, 'synthetic').write(out, extra)
    return out


def main(cfg: PairsConfig, world_dir: str | Path, out: str | Path) -> Path:
    """``rewag sim pairs``: load the world in ``world_dir`` and write VIGOR pairs to ``out``."""
    return write_pairs(World.load(world_dir), cfg, out, world_dir)
