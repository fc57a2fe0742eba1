"""
VIGOR-layout training pairs from real aerial imagery alone: the aerial warped to the ground.

Each panorama is the aerial image itself, seen from a camera ``camera_height_m`` above flat
ground (inverse perspective mapping, as `rewag_ros.model.view_warp` does for one 90 deg view, here
for the whole 2:1 equirectangular panorama): row ``v`` below the horizon looks at the ground
``h / tan(-elevation)`` metres away along the column's bearing. Above the horizon, and beyond the
image, the panorama is ``fill_value`` gray. Far rows read a coarser level of an image pyramid,
so the horizon does not alias.

The satellite tiles and the split files follow `rewag_ros.sim.pairs`: tiles of
``tile_size_m`` on a half-side stride grid, each panorama labelled with the four tiles that
hold it (the nearest first). Every image is used in ``orientations`` dihedral copies (rotations,
mirror images: other images to the network) and ``grid_offsets`` shifted tile grids per copy;
each (image, orientation, grid) is one city of the data set, ``W<image>d<orientation>o<grid>``.

The geometry is the view-warp matcher's, so a panorama crop at a pose equals `aerial_view` of
the tile at that pose up to resolution (tested).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from rewag_ros.base.config import check_ranges, param, to_dict
from rewag_ros.base.errors import ConfigError, DataError, ShapeError
from rewag_ros.io.image_file import write_rgb
from rewag_ros.io.staged_dir import staged_dir
from rewag_ros.io.vigor import (
    DatasetInfo,
    PairLabel,
    offset_m_to_delta_px,
    pano_name,
    satellite_name,
)
from rewag_ros.sim.pairs import tile_centres_for, write_splits
from rewag_ros.train.aerial_versions import dihedral

ORIENTATIONS = (1, 2, 4, 8)


@dataclass(frozen=True)
class WarpedPairsConfig:
    """Panoramas warped from aerial imagery, and the tiles they are labelled with."""

    aerial_mpp: float = param(0.25, 'resolution the imagery is read at (m/px)', (0.02, 2.0))
    tile_size_m: float = param(120.0, 'side of a satellite tile (m; stride: half of it)',
                               (10.0, 1000.0))
    sat_px: int = param(256, 'side of a satellite tile (px)', (16, 4096))
    pano_width: int = param(512, 'panorama width (px; 2:1 equirectangular)', (16, 8192))
    camera_height_m: tuple[float, float] = param((1.6, 2.8), 'camera height above the ground, '
                                                 'drawn per panorama (m)', (0.1, 100.0))
    panoramas_per_tile: int = param(4, 'panoramas per tile of each grid', (1, 1000))
    orientations: int = param(8, 'dihedral copies of each image (1, 2, 4 or 8)', (1, 8))
    grid_offsets: int = param(3, 'randomly shifted tile grids per copy', (1, 64))
    fill_value: int = param(127, 'gray of the panorama above the horizon', (0, 255))
    jpeg_quality: int = param(92, 'JPEG quality of the panoramas', (1, 100))
    test_fraction: float = param(0.1, 'fraction of panoramas in the test split', (0.0, 0.999))
    seed: int = param(0, 'seed of the grids, positions and camera heights')

    def __post_init__(self):
        check_ranges(self)
        if self.orientations not in ORIENTATIONS:
            raise ConfigError(f'WarpedPairsConfig.orientations must be one of {ORIENTATIONS}, '
                              f'got {self.orientations}')
        lo, hi = self.camera_height_m
        if lo > hi:
            raise ConfigError(f'WarpedPairsConfig.camera_height_m: low {lo} > high {hi}')
        if self.pano_width % 2:
            raise ConfigError(f'WarpedPairsConfig.pano_width must be even, got '
                              f'{self.pano_width}')


def aerial_pyramid(aerial: np.ndarray, levels: int = 8) -> list[np.ndarray]:
    """``aerial: (R, C, 3) uint8`` -> the image and its successive 2x reductions."""
    out = [np.ascontiguousarray(aerial)]
    while len(out) < levels and min(out[-1].shape[:2]) >= 4:
        out.append(cv2.pyrDown(out[-1]))
    return out


def ground_panorama(pyramid: list[np.ndarray], mpp: float, east_m: float, north_m: float,
                    height_m: float, width: int, fill: int = 127) -> np.ndarray:
    """
    Equirectangular ``(width / 2, width, 3)`` uint8 panorama of the flat ground of ``pyramid``.

    ``pyramid[0]: (R, C, 3)`` is north-up at ``mpp`` m/px; the camera stands ``east_m`` east of
    its left edge and ``north_m`` north of its *top* edge (so ``north_m <= 0`` inside), looking
    north at the centre column (VIGOR's panorama convention).
    """
    if not pyramid or pyramid[0].ndim != 3 or pyramid[0].shape[2] != 3:
        raise ShapeError('ground_panorama: pyramid[0] must be an (R, C, 3) image')
    h = width // 2
    u = np.arange(width)
    bearing = 2.0 * np.pi * (u + 0.5) / width - np.pi                  # (W,) clockwise from N
    elev = np.pi / 2 - np.pi * (np.arange(h // 2, h) + 0.5) / h         # (h/2,) < 0: the ground
    dist = height_m / np.tan(-elev)
    # a column's footprint across the ray: pick the level whose pixel is about that wide
    across = dist * 2.0 * np.pi / width
    level = np.clip(np.floor(np.log2(np.maximum(across / mpp, 1.0))), 0,
                    len(pyramid) - 1).astype(int)
    out = np.full((h, width, 3), fill, np.uint8)
    for lv in np.unique(level):
        rows = np.nonzero(level == lv)[0]
        d = dist[rows][:, None]
        scale = mpp * 2.0 ** lv
        # pixel centres: level-lv column x covers [x, x + 1) * scale metres
        mx = ((east_m + d * np.sin(bearing)) / scale - 0.5).astype(np.float32)
        my = ((-(north_m + d * np.cos(bearing))) / scale - 0.5).astype(np.float32)
        out[h // 2 + rows] = cv2.remap(pyramid[lv], mx, my, cv2.INTER_LINEAR,
                                       borderMode=cv2.BORDER_CONSTANT, borderValue=(fill,) * 3)
    return out


def _city(pyr: list[np.ndarray], cfg: WarpedPairsConfig, rng: np.random.Generator, out: Path,
          city: str) -> tuple[int, int] | None:
    """Write one city (one oriented image's `aerial_pyramid`, one grid); counts or None."""
    img, mpp, s, half = pyr[0], cfg.aerial_mpp, cfg.tile_size_m, cfg.tile_size_m / 2
    w_m, h_m = img.shape[1] * mpp, img.shape[0] * mpp
    nx, ny = int((w_m - s) // half) + 1, int((h_m - s) // half) + 1
    if nx < 2 or ny < 2:
        return None
    ox = rng.uniform(0.0, w_m - s - (nx - 1) * half)
    oy = rng.uniform(0.0, h_m - s - (ny - 1) * half)          # from the top edge, southwards
    ymin = h_m - oy - s - (ny - 1) * half                      # frame: y north of bottom edge
    n = cfg.panoramas_per_tile * nx * ny
    pts = np.stack([ox + half + rng.uniform(0, (nx - 1) * half, n),
                    ymin + half + rng.uniform(0, (ny - 1) * half, n)], 1)
    ij, centres = tile_centres_for(pts, (ox, ymin), s)
    dirs = [out / city / 'panorama', out / city / 'satellite', out / 'splits' / city]
    for d in dirs:
        d.mkdir(parents=True)
    names = {}
    for i in range(nx):
        for j in range(ny):
            cx, cy = ox + half + i * half, ymin + half + j * half
            # names only need to be unique within the city; lat/lon carry the grid position
            names[(i, j)] = satellite_name(cy * 1e-5, cx * 1e-5)
            c0, r0 = round((cx - half) / mpp), round((h_m - cy - half) / mpp)
            side = round(s / mpp)
            tile = cv2.resize(img[r0:r0 + side, c0:c0 + side], (cfg.sat_px, cfg.sat_px),
                              interpolation=cv2.INTER_AREA)
            write_rgb(dirs[1] / names[(i, j)], tile, 'satellite tile')
    heights = rng.uniform(*cfg.camera_height_m, n)
    labels = []
    for k in tqdm(range(n), desc=city, unit='pano', leave=False):
        x, y = pts[k]
        pano = ground_panorama(pyr, mpp, x, y - h_m, heights[k], cfg.pano_width,
                               cfg.fill_value)
        name = pano_name(f'{city}p{k:05d}', y * 1e-5, x * 1e-5)
        write_rgb(dirs[0] / name, pano, 'panorama', cfg.jpeg_quality)
        delta = offset_m_to_delta_px(pts[k][None] - centres[k], s / cfg.sat_px)
        labels.append(PairLabel(name, tuple(names[tuple(t)] for t in ij[k]), delta))
    test = rng.uniform(size=n) < cfg.test_fraction
    write_splits(dirs[2], labels, test, list(names.values()))
    return n, len(names)


def write_warped_pairs(images: list[tuple[str, np.ndarray]], cfg: WarpedPairsConfig,
                       out: str | Path) -> Path:
    """
    Write the pairs of ``images`` (each ``(name, (R, C, 3) uint8)`` at ``cfg.aerial_mpp``).

    Written into a temporary sibling of ``out`` and renamed at the end, so a failure leaves
    nothing that a trainer would read. `DataError` if ``out`` exists or no image holds 2 x 2
    tiles of ``cfg.tile_size_m``.
    """
    out = Path(out)
    if out.exists():
        raise DataError(f'{out} exists; pick a new output folder')
    with staged_dir(out) as tmp:
        rng = np.random.default_rng(cfg.seed)
        cities, counts = {}, {}
        for i, (name, image) in enumerate(images):
            if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
                raise ShapeError(f'{name}: expected an (R, C, 3) uint8 image, got '
                                 f'{image.shape} {image.dtype}')
            for k, img in enumerate(dihedral(image)[:cfg.orientations]):
                pyr = aerial_pyramid(img)          # once per copy: every grid reads it
                for g in range(cfg.grid_offsets):
                    city = f'W{i}d{k}o{g}'
                    got = _city(pyr, cfg, rng, tmp, city)
                    if got is not None:
                        cities[city], counts[city] = name, got
        if not cities:
            sizes = ', '.join(f'{n} ({im.shape[1] * cfg.aerial_mpp:.0f} x '
                              f'{im.shape[0] * cfg.aerial_mpp:.0f} m)' for n, im in images)
            raise DataError(f'no image holds 2 x 2 tiles of {cfg.tile_size_m} m at '
                            f'{cfg.aerial_mpp} m/px (needs {1.5 * cfg.tile_size_m:.0f} m '
                            f'across): {sizes}; use larger imagery or a smaller tile_size_m')
        mpp = cfg.tile_size_m / cfg.sat_px
        extra = {'warped_pairs_config': to_dict(cfg), 'tile_size_m': cfg.tile_size_m,
                 'tile_stride_m': cfg.tile_size_m / 2,
                 'panorama': {'width': cfg.pano_width, 'height': cfg.pano_width // 2,
                              'north': 'centre column', 'camera_height_m':
                              list(cfg.camera_height_m)},
                 'sources': cities,
                 'counts': {c: {'panoramas': p, 'satellite': t} for c, (p, t) in
                            counts.items()}}
        DatasetInfo({c: mpp for c in cities}, {c: cfg.sat_px for c in cities},
                    'warped').write(tmp, extra)
    return out
