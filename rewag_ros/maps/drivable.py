"""
Drivable-area map: where a ground vehicle can be, as a raster next to the tile database.

A car drives on roads. `DrivableMap` is a boolean raster over the map frame (``True`` on a
carriageway, widened by a margin for odometry drift and mapping error) that the localizer can use
as a prior (``road_prior``): particles start on it only, and a particle off it can
lose ``drivable_penalty`` nats of log-weight per update
(`rewag_ros.localization.localizer`). It is not part of ReWAG; it is the map prior robotics
teams add when a road map (OpenStreetMap, or the
simulator's road graph) is at hand: `from_osm` reads any ``.osm.pbf`` extract into the tile DB's
map frame (a real GeoTIFF deployment); `rewag_ros.sim.map_sources.world_drivable` gives a
simulator world's road graph.

Layout: ``mask[iy, ix]`` covers ``x in [xmin + ix mpp, xmin + (ix + 1) mpp)`` and the same for
``y`` from ``ymin`` (row 0 is the *south* edge: array rows follow the map frame's +y, not an
image's). File: ``drivable.npz`` in the DB folder (bit-packed mask, no pickle) plus
``drivable.yaml`` with the resolved `DrivableConfig` and the source.

Road directions (optional, ``directions (H, W) uint8``): bit ``k`` of a cell is set when a road
running at an angle in ``[k, k + 1) * 180 / DIRECTION_BINS`` degrees (mod 180: a road has no
way) covers it. `contains` with a ``heading`` then answers "on a road that runs along this
heading", which the localizer can use to start particles only where the robot could be driving
with its compass heading (`LocalizerConfig.init_heading_tolerance_deg`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import yaml

from rewag_ros.base.config import to_dict
from rewag_ros.base.errors import ConfigError, DatabaseError, ShapeError
from rewag_ros.io.osm import HIGHWAY_CLASS, ROAD_CLASS_WIDTH_M, line_parts, tag_column

DIRECTION_BINS = 8           # road-direction bins over [0, 180) degrees: 22.5 degrees each
FILE_NAME = 'drivable.npz'
CONFIG_NAME = 'drivable.yaml'
OSM_LANE_WIDTH_M = 3.0       # carriageway width per lane when a way has no width tag
__all__ = ['CONFIG_NAME', 'DIRECTION_BINS', 'FILE_NAME', 'OSM_LANE_WIDTH_M', 'DrivableConfig',
           'DrivableMap', 'from_osm', 'from_segments']


@dataclass(frozen=True)
class DrivableConfig:
    """How a road graph becomes a drivable raster."""

    mpp: float = 2.0          # raster resolution, metres per cell
    margin_m: float = 4.0     # added to each side of a carriageway (drift, sidewalk, map error)

    def __post_init__(self):
        if not self.mpp > 0:
            raise ConfigError(f'drivable mpp must be > 0, got {self.mpp}')
        if self.margin_m < 0:
            raise ConfigError(f'drivable margin_m must be >= 0, got {self.margin_m}')


@dataclass(frozen=True)
class DrivableMap:
    """
    Boolean raster ``mask (H, W)`` with south-west corner ``(xmin, ymin)`` and cell ``mpp``.

    ``directions (H, W) uint8`` (optional): road-direction bits per cell (module docstring).
    """

    mask: np.ndarray
    xmin: float
    ymin: float
    mpp: float
    directions: np.ndarray | None = None

    def __post_init__(self):
        if self.mask.ndim != 2 or self.mask.dtype != np.bool_:
            raise ShapeError(f'drivable mask must be a 2-D bool array, got '
                             f'{self.mask.dtype}{self.mask.shape}')
        if self.directions is not None and (self.directions.shape != self.mask.shape
                                            or self.directions.dtype != np.uint8):
            raise ShapeError(f'road directions must be uint8{self.mask.shape}, got '
                             f'{self.directions.dtype}{self.directions.shape}')
        if not self.mpp > 0:
            raise ConfigError(f'drivable mpp must be > 0, got {self.mpp}')

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) covered by the raster."""
        h, w = self.mask.shape
        return self.xmin, self.ymin, self.xmin + w * self.mpp, self.ymin + h * self.mpp

    @property
    def fraction(self) -> float:
        """Share of the raster that is drivable."""
        return float(self.mask.mean()) if self.mask.size else 0.0

    def direction_bits(self, heading: float, tolerance_rad: float) -> int:
        """Bits of the direction bins whose centre is within ``tolerance_rad`` of ``heading``."""
        width = np.pi / DIRECTION_BINS
        centres = (np.arange(DIRECTION_BINS) + 0.5) * width
        d = np.abs(np.mod(centres - heading + np.pi / 2, np.pi) - np.pi / 2)   # mod 180 deg
        # half a bin more: a road anywhere in a bin may run exactly along the heading
        return int(sum(1 << k for k in np.flatnonzero(d <= tolerance_rad + width / 2)))

    def contains(self, xy: np.ndarray, heading: float | None = None,
                 tolerance_rad: float = 0.0) -> np.ndarray:
        """
        Points ``(N, 2)`` map-frame metres -> bool ``(N,)``; ``False`` outside the raster.

        With ``heading`` (ENU yaw, rad): only cells of a road running within ``tolerance_rad``
        of it (either way); needs ``directions``.
        """
        if heading is not None and self.directions is None:
            raise DatabaseError('this drivable map has no road directions; rebuild it with '
                                '`rewag db drivable` to use a heading')
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ShapeError(f'points must have shape (N, 2), got {xy.shape}')
        h, w = self.mask.shape
        ix = np.floor((xy[:, 0] - self.xmin) / self.mpp)
        iy = np.floor((xy[:, 1] - self.ymin) / self.mpp)
        inside = (ix >= 0) & (ix < w) & (iy >= 0) & (iy < h)   # NaN compares False: outside
        out = np.zeros(xy.shape[0], dtype=bool)
        iy, ix = iy[inside].astype(np.intp), ix[inside].astype(np.intp)
        if heading is None:
            out[inside] = self.mask[iy, ix]
        else:
            out[inside] = (self.directions[iy, ix]
                           & self.direction_bits(float(heading), float(tolerance_rad))) > 0
        return out

    def save(self, folder: str | Path, cfg: DrivableConfig | None = None,
             source: dict | None = None) -> Path:
        """Write ``folder/drivable.npz`` (+ ``drivable.yaml`` with config and source)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / FILE_NAME
        extra = {} if self.directions is None else {'directions': self.directions}
        np.savez_compressed(path, bits=np.packbits(self.mask, axis=None),
                            shape=np.asarray(self.mask.shape, np.int64),
                            origin=np.asarray([self.xmin, self.ymin, self.mpp], np.float64),
                            **extra)
        # Without the config only the cell size is known (the margin is baked into the mask).
        meta = {'config': to_dict(cfg) if cfg is not None else {'mpp': self.mpp},
                'source': source or {}, 'shape': list(self.mask.shape),
                'bounds': list(self.bounds), 'drivable_fraction': round(self.fraction, 6)}
        (folder / CONFIG_NAME).write_text(yaml.safe_dump(meta, sort_keys=False))
        return path

    @classmethod
    def load(cls, folder: str | Path) -> DrivableMap:
        """Read ``folder/drivable.npz``; `DatabaseError` with the reason if it is unusable."""
        path = Path(folder) / FILE_NAME
        try:
            with np.load(path, allow_pickle=False) as z:
                shape = tuple(int(v) for v in z['shape'])
                xmin, ymin, mpp = (float(v) for v in z['origin'])
                bits = z['bits']
                directions = z['directions'] if 'directions' in z.files else None
        except (OSError, KeyError, ValueError) as exc:
            raise DatabaseError(f'{path}: unreadable drivable map ({exc}); rebuild it with '
                                f'`rewag db drivable`') from exc
        n = int(np.prod(shape))
        if len(shape) != 2 or bits.size * 8 < n:
            raise DatabaseError(f'{path}: drivable map of shape {shape} holds only '
                                f'{bits.size * 8} bits; rebuild it with `rewag db drivable`')
        mask = np.unpackbits(bits, count=n).astype(bool).reshape(shape)
        try:
            return cls(mask, xmin, ymin, mpp, directions)
        except ShapeError as exc:
            raise DatabaseError(f'{path}: {exc}; rebuild it with `rewag db drivable`') from exc


def from_segments(a: np.ndarray, b: np.ndarray, half_width_m: np.ndarray,
                  bounds: tuple[float, float, float, float],
                  cfg: DrivableConfig = DrivableConfig()) -> DrivableMap:
    """
    Rasterise road segments ``a, b (E, 2)`` of half-widths ``(E,)`` over ``bounds``.

    Each segment becomes a band of half-width ``half_width_m + cfg.margin_m`` with round caps
    (so junctions and bends are closed). Each band also sets its direction bit.
    """
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    hw = np.asarray(half_width_m, np.float64).reshape(-1)
    if a.ndim != 2 or a.shape[1] != 2 or b.shape != a.shape or hw.shape != (a.shape[0],):
        raise ShapeError(f'segments must be a, b (E, 2) and half widths (E,), got {a.shape}, '
                         f'{b.shape}, {hw.shape}')
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    w = max(1, int(np.ceil((xmax - xmin) / cfg.mpp)))
    h = max(1, int(np.ceil((ymax - ymin) / cfg.mpp)))
    directions = np.zeros((h, w), np.uint8)
    shift = 4                                  # cv2 fixed point: 1/16 cell precision
    # cv2 puts integer coordinates on cell centres; a cell here starts at xmin + ix * mpp.
    pa = np.round(((a - (xmin, ymin)) / cfg.mpp - 0.5) * (1 << shift)).astype(np.int64)
    pb = np.round(((b - (xmin, ymin)) / cfg.mpp - 0.5) * (1 << shift)).astype(np.int64)
    # cv2 thickness is a full width in whole cells; at least one cell so no road vanishes.
    thick = np.maximum(1, np.round(2.0 * (hw + cfg.margin_m) / cfg.mpp)).astype(int)
    angle = np.mod(np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0]), np.pi)
    kbin = np.minimum((angle / (np.pi / DIRECTION_BINS)).astype(int), DIRECTION_BINS - 1)
    for k in np.unique(kbin).tolist():
        canvas = np.zeros((h, w), np.uint8)   # cv2 draws values, not bits: one canvas per bin
        sel = kbin == k
        for p, q, t in zip(pa[sel].tolist(), pb[sel].tolist(), thick[sel].tolist()):
            cv2.line(canvas, tuple(p), tuple(q), 1, thickness=t, lineType=cv2.LINE_8,
                     shift=shift)
        directions |= canvas << k
    return DrivableMap(directions > 0, xmin, ymin, cfg.mpp, directions)


def _metres(value) -> float:
    """Read an OSM ``width`` / ``lanes`` tag as a positive number, else NaN (``'7 m'`` -> 7)."""
    try:
        v = float(str(value).strip().split()[0].replace(',', '.'))
    except (IndexError, ValueError):
        return float('nan')
    return v if np.isfinite(v) and v > 0 else float('nan')


def osm_road_width_m(highway, width=None, lanes=None, oneway=None) -> float:
    """
    Return the carriageway width (m) of one OSM way.

    Its ``width`` tag, else ``lanes`` x `OSM_LANE_WIDTH_M`, else the width of its road class
    (`rewag_ros.io.osm`), halved on a one-way way (OSM draws a dual carriageway as two one-way
    ways).
    """
    w = _metres(width)
    if np.isfinite(w):
        return w
    n = _metres(lanes)
    if np.isfinite(n):
        return n * OSM_LANE_WIDTH_M
    base = ROAD_CLASS_WIDTH_M[HIGHWAY_CLASS.get(str(highway).replace('_link', ''), 4)]
    return float(base) * (0.5 if str(oneway) in ('yes', 'true', '1', '-1') else 1.0)


def from_osm(pbf: str | Path, geo_origin: tuple[float, float],
             bounds: tuple[float, float, float, float],
             cfg: DrivableConfig = DrivableConfig()) -> tuple[DrivableMap, dict]:
    """
    Drivable map of the OSM ``highway`` ways a car may use (pyrosm's ``driving`` network).

    ``geo_origin (lat0, lon0)`` and ``bounds`` are the tile DB's map frame (ENU metres at the
    origin: the frame `rewag_ros.io.imagery` reprojects a GeoTIFF into), so the raster lines up
    with the tiles. Only ways within ``bounds`` (plus a 100 m border) are read. Widths:
    `osm_road_width_m`; the margin of ``cfg`` is added as for a simulator world.
    """
    import warnings

    from rewag_ros.base.geodesy import LocalTangentPlane
    from rewag_ros.io.imagery import local_frame_proj4
    try:
        import pyrosm
        from rasterio.warp import transform_bounds
    except ImportError as exc:     # pragma: no cover - dependencies of the package
        raise DatabaseError(f'reading OpenStreetMap needs pyrosm and rasterio ({exc})') from exc
    pbf = Path(pbf)
    if not pbf.is_file():
        raise DatabaseError(f'OSM file {pbf} does not exist; give an .osm.pbf extract that '
                            f'covers the tile DB (e.g. from download.geofabrik.de)')
    lat0, lon0 = float(geo_origin[0]), float(geo_origin[1])
    border = 100.0                     # ways that start just outside still cross the area
    xmin, ymin, xmax, ymax = (float(v) for v in bounds)
    # densified edges: the map frame is not aligned with lon/lat
    bbox = list(transform_bounds(local_frame_proj4(lat0, lon0), 'EPSG:4326', xmin - border,
                                 ymin - border, xmax + border, ymax + border, densify_pts=21))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter('ignore')   # pyrosm's pandas/shapely deprecation chatter
            roads = pyrosm.OSM(str(pbf), bounding_box=bbox).get_network(network_type='driving')
    except Exception as exc:     # pyrosm's parser raises bare errors on a corrupt file
        raise DatabaseError(f'{pbf}: not a readable OSM .pbf extract ({exc})') from exc
    if roads is None or len(roads) == 0:
        raise DatabaseError(f'{pbf}: no drivable OSM roads within the tile DB area (lon/lat box '
                            f'{", ".join(f"{v:.5f}" for v in bbox)}); give an extract that '
                            f'covers it')
    ltp = LocalTangentPlane(lat0, lon0)
    a, b, hw = [], [], []
    for geom, *tags in zip(roads.geometry, *(tag_column(roads, k) for k in
                                             ('highway', 'width', 'lanes', 'oneway'))):
        if geom is None:
            continue
        half = 0.5 * osm_road_width_m(*tags)
        for ll in line_parts(geom):
            if len(ll) < 2:
                continue
            e, n, _ = ltp.to_enu(ll[:, 1], ll[:, 0])
            xy = np.stack([e, n], 1)
            a.append(xy[:-1])
            b.append(xy[1:])
            hw.append(np.full(len(xy) - 1, half))
    if not a:
        raise DatabaseError(f'{pbf}: the OSM roads in the tile DB area have no line geometry')
    m = from_segments(np.concatenate(a), np.concatenate(b), np.concatenate(hw), bounds, cfg)
    return m, {'type': 'osm', 'path': str(pbf.resolve()), 'ways': len(roads),
               'segments': int(sum(len(v) for v in a)), 'bbox_lonlat': bbox,
               'geo_origin': [lat0, lon0]}
