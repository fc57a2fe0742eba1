"""
Satellite tile database: a grid of tiles embedded once by the satellite branch, memory-mapped.

Layout of a database directory::

    db.yaml          metadata (format, grid, bounds, frame/CRS, geodetic origin, m/px, model
                     identity + config hash + tile geometry, source (a GeoTIFF's path(s), CRS,
                     bands used and their colour interpretation), build config, counts)
    embeddings.npy   (T, D) float16, row = flat tile id ``iy * nx + ix`` (see `TileGrid`)
    valid.npy        (T,) bool: the tile has imagery over at least ``min_valid_fraction``
    overview.png     north-up RGB map of the whole area (for plots), bounds = grid bounds
    build_config.yaml  the resolved `DbBuildConfig`
    drivable.npz     optional drivable-area raster (`rewag_ros.maps.drivable`, `rewag db drivable`)

Tile ``t`` covers its ``tile_size_m`` square; the satellite branch sees the model's
``sat_footprint_m`` square centred on the tile centre (so neighbouring footprints overlap when
the footprint is larger than the tile), rendered at ``sat_px`` pixels. `TileDatabase.open`
memory-maps the embeddings (``mmap_mode='r'``, ``allow_pickle=False``): opening is O(1) in the
number of tiles and only rows that particles touch are ever read.

A source is anything with ``bounds -> (xmin, ymin, xmax, ymax)`` (metres, local ENU frame),
``geo_origin -> (lat0, lon0)`` and ``render_satellite(xmin, ymin, xmax, ymax, px) -> (px, px, 3)
uint8`` north-up: a simulator `World` or a `rewag_ros.io.imagery.GeoRaster`. Building (rendering
and embedding, with its `DbBuildConfig`) lives in `rewag_ros.maps.tile_db_builder`; it writes
into a hidden sibling folder renamed into place when complete (`rewag_ros.maps.db_staging`), so
`open` never sees a partial build.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from rewag_ros.base.config import config_hash
from rewag_ros.base.errors import DatabaseError, ShapeError
from rewag_ros.maps.drivable import FILE_NAME as DRIVABLE_FILE
from rewag_ros.maps.drivable import DrivableMap
from rewag_ros.maps.locate_kernel import locate_points
from rewag_ros.maps.tile_grid import TileGrid

FORMAT = 'rewag-tile-db-1'
META_NAME = 'db.yaml'
EMB_NAME = 'embeddings.npy'
VALID_NAME = 'valid.npy'
OVERVIEW_NAME = 'overview.png'


def grid_for(bounds, tile_size_m: float, cover: str = 'full') -> TileGrid:
    """
    Tile grid for an area: ``full`` covers every point of ``bounds`` with whole tiles.

    The grid is centred on the area (it overhangs each side by the same amount, less than half
    a tile; an excess below 1 % of a tile is left uncovered instead of adding a row);
    ``inside`` keeps only whole tiles inside the bounds (`TileGrid.covering`).
    """
    if cover == 'inside':
        return TileGrid.covering(*bounds, tile_size_m=tile_size_m)
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    if not (xmax > xmin and ymax > ymin):
        raise DatabaseError(f'empty area {bounds}')
    # 1 % of a tile of slack: a 240.1 m wide raster (UTM scale factor) gets 4, not 5, tiles.
    nx = max(1, int(np.ceil((xmax - xmin) / tile_size_m - 0.01)))
    ny = max(1, int(np.ceil((ymax - ymin) / tile_size_m - 0.01)))
    x0 = (xmin + xmax) / 2 - nx * tile_size_m / 2
    y0 = (ymin + ymax) / 2 - ny * tile_size_m / 2
    return TileGrid(float(tile_size_m), nx, ny, float(x0), float(y0))


def model_geometry(model) -> dict:
    """Tile geometry a model was trained for (what a DB must match)."""
    cfg = model.cfg
    return {'tile_size_m': float(cfg.tile_size_m), 'sat_footprint_m': float(cfg.sat_footprint_m),
            'sat_px': int(cfg.sat_px), 'embedding_dim': int(cfg.embedding_dim)}


def source_description(source) -> dict:
    """Source metadata for ``db.yaml`` (its ``describe()`` if it has one)."""
    describe = getattr(source, 'describe', None)
    if callable(describe):
        desc = describe()
    else:
        desc = {'type': type(source).__name__}
        if getattr(source, 'path', None) is not None:
            desc['path'] = str(source.path)
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in desc.items()}


def frame_description(source) -> dict:
    """Map-frame metadata for ``db.yaml``: kind, CRS, geodetic origin."""
    local_crs = getattr(source, 'local_crs', None)
    lat0, lon0 = (float(v) for v in source.geo_origin)
    if local_crs is not None:
        crs = local_crs.to_proj4() if hasattr(local_crs, 'to_proj4') else str(local_crs)
        kind = 'enu_ortho'
    else:
        crs = f'ENU local tangent plane at lat {lat0}, lon {lon0} (WGS84)'
        kind = 'enu_local'
    return {'kind': kind, 'crs': crs, 'geo_origin': [lat0, lon0]}


class TileDatabase:
    """An opened (memory-mapped) tile database; see the module docstring."""

    def __init__(self, path: Path, meta: dict, embeddings: np.ndarray, valid: np.ndarray):
        self.path = Path(path)
        self.meta = meta
        g = meta['grid']
        self.grid = TileGrid(float(g['tile_size_m']), int(g['nx']), int(g['ny']),
                             float(g['x0']), float(g['y0']))
        self.embeddings = embeddings
        self.valid = valid
        self._s = self.grid.tile_size_m
        self._origin = np.array([self.grid.x0, self.grid.y0])
        self._drivable: Any = None

    @property
    def drivable(self):
        """Return the `DrivableMap` stored with the DB (read on first use), or ``None``."""
        if self._drivable is None and (self.path / DRIVABLE_FILE).is_file():
            self._drivable = DrivableMap.load(self.path)
        return self._drivable

    # ---- properties --------------------------------------------------------------------------
    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the grid in metres (map frame)."""
        return self.grid.bounds

    @property
    def tile_size_m(self) -> float:
        """Side of one tile in metres."""
        return self._s

    @property
    def num_tiles(self) -> int:
        """Return the number of tiles T."""
        return self.grid.num_tiles

    @property
    def geo_origin(self) -> tuple[float, float] | None:
        """(lat0, lon0) of the map frame, if georeferenced."""
        origin = self.meta.get('frame', {}).get('geo_origin')
        return None if origin is None else (float(origin[0]), float(origin[1]))

    @property
    def model_identity(self) -> str:
        """Identity string of the model that embedded the tiles."""
        return self.meta['model']['identity']

    # ---- lookups -----------------------------------------------------------------------------
    def locate(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Points ``(N, 2)`` -> tile ids ``(N,)`` int64 (-1: outside/invalid), offsets ``(N, 2)``.

        Offsets are (east, north) metres from the centre of the point's tile (one compiled
        pass, `rewag_ros.maps.locate_kernel`: this is the filter's per-particle bookkeeping).
        """
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ShapeError(f'points must have shape (N, 2), got {xy.shape}')
        return locate_points(xy, self._origin, self._s, self.grid.nx, self.grid.ny,
                             self._valid_flags)

    @property
    def _valid_flags(self) -> np.ndarray | None:
        """Give ``valid`` as a bool array in memory, None if all are valid (checked once)."""
        if not hasattr(self, '_valid_cache'):
            valid = np.ascontiguousarray(self.valid, np.bool_)
            self._valid_cache = None if valid.all() else valid
        return self._valid_cache

    def overview(self) -> tuple[np.ndarray | None, tuple[float, float, float, float]]:
        """North-up RGB overview ``(H, W, 3)`` uint8 of the grid (None if missing) and bounds."""
        p = self.path / OVERVIEW_NAME
        img = cv2.imread(str(p), cv2.IMREAD_COLOR) if p.is_file() else None
        return (None if img is None else img[:, :, ::-1].copy()), self.bounds

    # ---- open --------------------------------------------------------------------------------
    @classmethod
    def open(cls, path: str | Path, model=None, tile_size_m: float | None = None,
             model_identity: str | None = None) -> TileDatabase:
        """
        Memory-map the database at ``path``; refuse it if it does not fit ``model``.

        With ``model`` the stored model identity and tile geometry must match (a DB embedded
        by other weights is meaningless to this model); ``tile_size_m`` checks the grid.
        ``model_identity`` may be passed instead of recomputing ``model.identity``.
        """
        path = Path(path)
        meta_path = path / META_NAME
        if not meta_path.is_file():
            raise DatabaseError(f'{path} is not a tile database (no {META_NAME}); build one '
                                'with `rewag db build`')
        try:
            meta = yaml.safe_load(meta_path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise DatabaseError(f'{meta_path}: corrupt metadata: {exc}') from exc
        if meta.get('format') != FORMAT:
            raise DatabaseError(f'{path}: format {meta.get("format")!r}, expected {FORMAT!r}')
        try:
            emb = np.load(path / EMB_NAME, mmap_mode='r', allow_pickle=False)
            valid = np.load(path / VALID_NAME, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise DatabaseError(f'{path}: cannot read the embedding arrays: {exc}') from exc
        g = meta['grid']
        t = int(g['nx']) * int(g['ny'])
        d = int(meta['model']['geometry']['embedding_dim'])
        if emb.shape != (t, d) or emb.dtype != np.float16 or valid.shape != (t,):
            raise DatabaseError(f'{path}: embeddings {emb.shape} {emb.dtype} / valid '
                                f'{valid.shape} do not match the {g["nx"]}x{g["ny"]} grid '
                                f'and D={d} in {META_NAME} (corrupt or partial build)')
        db = cls(path, meta, emb, valid.astype(bool))
        if tile_size_m is not None and abs(db.tile_size_m - float(tile_size_m)) > 1e-9:
            raise DatabaseError(f'{path}: tiles are {db.tile_size_m} m but {tile_size_m} m '
                                'were requested; rebuild the database with that tile size')
        if model is not None:
            db.check_model(model, model_identity)
        return db

    def check_model(self, model, identity: str | None = None) -> None:
        """Raise `DatabaseError` unless ``model`` is the one (weights + geometry) that built us."""
        want = model_geometry(model)
        have = self.meta['model']['geometry']
        diff = {k: (have.get(k), v) for k, v in want.items() if have.get(k) != v}
        if diff:
            raise DatabaseError(f'{self.path}: tile geometry differs from the model\'s '
                                f'(db vs model): {diff}; rebuild with `rewag db build`')
        identity = identity or model.identity
        if identity != self.model_identity:
            raise DatabaseError(
                f'{self.path}: built by model {self.model_identity} '
                f'({self.meta["model"].get("weights") or "unknown weights"}) but the loaded '
                f'model is {identity}; rebuild the database with these weights '
                '(`rewag db build --weights ...`)')


def write_metadata(out: Path, grid: TileGrid, model, identity: str, frame: dict, source: dict,
                   build: dict, valid: np.ndarray, weights_path=None,
                   overview_px_per_tile: int | None = None) -> dict:
    """Write ``db.yaml`` and ``valid.npy`` for embeddings already in ``out/embeddings.npy``."""
    geom = model_geometry(model)
    np.save(out / VALID_NAME, np.asarray(valid, dtype=bool), allow_pickle=False)
    meta = {
        'format': FORMAT,
        'grid': grid.to_dict(),
        'bounds': list(grid.bounds),
        'frame': frame,
        'metres_per_pixel': geom['sat_footprint_m'] / geom['sat_px'],
        'model': {'identity': identity, 'config_hash': config_hash(model.cfg),
                  'variant': model.cfg.variant, 'backbone': model.cfg.backbone,
                  'weights': None if weights_path is None else str(weights_path),
                  'geometry': geom},
        'source': source,
        'overview': None if overview_px_per_tile is None else {
            'file': OVERVIEW_NAME, 'px_per_tile': overview_px_per_tile,
            'bounds': list(grid.bounds)},
        'build': {**build, 'num_tiles': grid.num_tiles, 'num_valid': int(np.sum(valid)),
                  'bytes_embeddings': int(grid.num_tiles * geom['embedding_dim'] * 2)},
    }
    (out / META_NAME).write_text(yaml.safe_dump(meta, sort_keys=False))
    return meta
