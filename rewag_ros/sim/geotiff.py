"""
Whole-world satellite mosaic as a tiled, georeferenced GeoTIFF, rendered block by block.

The CRS is the world's own projected CRS (`World.crs_wkt`: ellipsoidal orthographic projection at
the geodetic origin, whose x/y are the map frame's east/north metres), so GDAL/rasterio readers
get pixel <-> map <-> WGS84 exactly. Memory stays bounded: one block of pixels at a time.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from tqdm import tqdm

from rewag_ros.base.errors import SimError
from rewag_ros.sim.config import SatelliteConfig
from rewag_ros.sim.world import World


def write_world_geotiff(world: World, path: str | Path, mpp: float = 0.5,
                        cfg: SatelliteConfig | None = None, block_px: int = 512,
                        max_px: int = 16384) -> Path:
    """Render the world's bounds at ``mpp`` m/px into a tiled RGB GeoTIFF at ``path``."""
    import rasterio
    from rasterio.transform import from_origin
    from rasterio.windows import Window
    xmin, ymin, xmax, ymax = world.bounds
    w = round((xmax - xmin) / mpp)
    h = round((ymax - ymin) / mpp)
    if max(w, h) > max_px:
        raise SimError(f'a {w}x{h} px GeoTIFF is too large (limit {max_px} px a side); '
                       'use a coarser mpp or render tiles on demand')
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    profile = {'driver': 'GTiff', 'width': w, 'height': h, 'count': 3, 'dtype': 'uint8',
               'crs': world.crs_wkt, 'transform': from_origin(xmin, ymax, mpp, mpp),
               'tiled': True, 'blockxsize': 256, 'blockysize': 256, 'compress': 'deflate',
               'photometric': 'RGB', 'interleave': 'pixel'}
    blocks = [(r, c) for r in range(0, h, block_px) for c in range(0, w, block_px)]
    with rasterio.open(path, 'w', **profile) as dst:
        for r, c in tqdm(blocks, desc='geotiff', unit='block'):
            bx0 = xmin + c * mpp
            by1 = ymax - r * mpp
            img = world.render_satellite(bx0, by1 - block_px * mpp, bx0 + block_px * mpp, by1,
                                         block_px, cfg)
            hh, ww = min(block_px, h - r), min(block_px, w - c)
            dst.write(np.moveaxis(img[:hh, :ww], 2, 0), window=Window(c, r, ww, hh))
        dst.update_tags(rewag_world='rewag_ros simulator', mpp=str(mpp))
    return path
