"""
The simulator `World`: a georeferenced 2.5D city rendered on demand from the air and the ground.

A world directory holds ``world.yaml`` (resolved `WorldConfig`, bounds, geodetic origin, format
version), ``roads.npz`` (the road graph) and, for OpenStreetMap worlds, ``features.npz`` (the
imported vector features). Procedural worlds are re-generated from their seed on load, which gives
byte-identical pixels; the stored road graph is checked against the regenerated one.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from rewag_ros.base.config import from_dict, to_dict
from rewag_ros.base.errors import ConfigError, GeometryError, ShapeError, SimError
from rewag_ros.base.geodesy import LocalTangentPlane
from rewag_ros.sim.camera import camera_matrix, render_view
from rewag_ros.sim.config import (
    CameraConfig,
    SatelliteConfig,
    WorldConfig,
    panorama_camera,
)
from rewag_ros.sim.raster import ChunkPool
from rewag_ros.sim.roads import RoadNetwork
from rewag_ros.sim.satellite import render_satellite

FORMAT_VERSION = 1
WORLD_FILE = 'world.yaml'
ROADS_FILE = 'roads.npz'
FEATURES_FILE = 'features.npz'


class World:
    """A world: bounds ``(xmin, ymin, xmax, ymax)`` in the ENU map frame, renderers, road graph."""

    def __init__(self, cfg: WorldConfig, source, network: RoadNetwork,
                 bounds: tuple[float, float, float, float], max_height_m: float = 90.0):
        self.cfg = cfg
        self.source = source
        self._network = network
        self._bounds = tuple(float(b) for b in bounds)
        self.max_height_m = float(max_height_m)
        self.pool = ChunkPool(source, cfg.chunk_px, cfg.mpp, cfg.cache_chunks)
        self.satellite_cfg = SatelliteConfig()
        self.camera_cfg = CameraConfig()

    # --- construction ------------------------------------------------------------------------
    @classmethod
    def create(cls, cfg: WorldConfig) -> World:
        """Build a world from its config (procedural from seed + size, or OSM from a file)."""
        if cfg.kind == 'osm':
            from rewag_ros.sim.osm import osm_world
            return cls(*osm_world(cfg))
        from rewag_ros.sim.city import CityPlan
        from rewag_ros.sim.city_raster import CityRasterizer
        plan = CityPlan(cfg)
        h = plan.half
        return cls(cfg, CityRasterizer(plan), plan.net, (-h, -h, h, h),
                   cfg.city.max_height_m + 10.0)

    @classmethod
    def procedural(cls, seed: int = 0, size_km: float = 1.0, **overrides) -> World:
        """Shorthand for a procedural world of ``size_km`` x ``size_km``."""
        return cls.create(from_dict(WorldConfig, dict(seed=seed, size_km=size_km, **overrides)))

    def save(self, directory: str | Path) -> Path:
        """Write the world directory (config, bounds, origin, road graph, OSM features)."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        meta = {'format_version': FORMAT_VERSION, 'bounds': list(self.bounds),
                'geo_origin': list(self.geo_origin), 'max_height_m': self.max_height_m,
                'crs_wkt': self.crs_wkt, 'num_road_edges': int(self.road_network().num_edges),
                'config': to_dict(self.cfg)}
        (directory / WORLD_FILE).write_text(yaml.safe_dump(meta, sort_keys=False))
        self._network.save(directory / ROADS_FILE)
        if hasattr(self.source, 'save_features'):
            self.source.save_features(directory / FEATURES_FILE)
        return directory

    @classmethod
    def load(cls, directory: str | Path) -> World:
        """Open a world directory written by `save`."""
        directory = Path(directory)
        path = directory / WORLD_FILE
        if not path.is_file():
            raise SimError(f'{directory} is not a world directory (no {WORLD_FILE}); make one '
                           'with `rewag sim world --out DIR`')
        meta = yaml.safe_load(path.read_text()) or {}
        if meta.get('format_version') != FORMAT_VERSION:
            raise SimError(f'{path}: world format {meta.get("format_version")} is not '
                           f'{FORMAT_VERSION}; re-create the world')
        try:
            cfg = from_dict(WorldConfig, meta['config'])
        except (KeyError, ConfigError) as exc:
            raise SimError(f'{path}: bad world config: {exc}') from exc
        if cfg.kind == 'osm':
            from rewag_ros.sim.osm import load_osm_world
            return cls(*load_osm_world(cfg, directory / FEATURES_FILE, meta))
        world = cls.create(cfg)
        stored = RoadNetwork.load(directory / ROADS_FILE)
        net = world.road_network()
        if stored.num_edges != net.num_edges or not np.allclose(stored.nodes, net.nodes):
            raise SimError(f'{directory}: the stored road graph differs from the one generated '
                           'from the seed (made by another simulator version?); re-create it')
        return world

    # --- geometry ----------------------------------------------------------------------------
    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the world in metres (ENU map frame)."""
        return self._bounds

    @property
    def geo_origin(self) -> tuple[float, float]:
        """(lat, lon) in degrees of the map-frame origin."""
        return float(self.cfg.geo_origin[0]), float(self.cfg.geo_origin[1])

    @property
    def ltp(self) -> LocalTangentPlane:
        """Local tangent plane at the geodetic origin (ENU <-> WGS84)."""
        return LocalTangentPlane(*self.geo_origin)

    @property
    def crs_wkt(self) -> str:
        """
        WKT of a projected CRS whose (x, y) equal the world's (east, north) metres.

        The ellipsoidal orthographic projection at the origin is the tangent-plane projection,
        identical to the ENU frame's horizontal coordinates at ground level.
        """
        from pyproj import CRS
        lat, lon = self.geo_origin
        return CRS.from_proj4(f'+proj=ortho +lat_0={lat} +lon_0={lon} +x_0=0 +y_0=0 '
                              '+ellps=WGS84 +units=m +no_defs').to_wkt()

    def road_network(self) -> RoadNetwork:
        """Return the road graph (nodes in metres, edges, classes, widths) matching the rasters."""
        return self._network

    def surface(self, xy) -> tuple[np.ndarray, np.ndarray]:
        """Points ``(P, 2)`` -> (height above ground ``(P,)``, material id ``(P,)``)."""
        xy = np.asarray(xy, dtype=float)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ShapeError(f'points must be (P, 2), got {xy.shape}')
        out_h = np.empty(len(xy), np.float32)
        out_m = np.empty(len(xy), np.uint8)
        c = self.pool.chunk_m
        keys = np.floor(xy / c).astype(np.int64)
        uniq, inv = np.unique(keys, axis=0, return_inverse=True)
        order = np.argsort(inv.reshape(-1), kind='stable')
        starts = np.searchsorted(inv.reshape(-1)[order], np.arange(len(uniq) + 1))
        for k, (cx, cy) in enumerate(uniq):           # one chunk at a time: any spread works
            sel = order[starts[k]:starts[k + 1]]
            lk = self.pool.lookup(cx * c, cy * c, cx * c, cy * c)
            idx = self.pool.flat_index(xy[sel, 0], xy[sel, 1], lk)
            out_h[sel], out_m[sel] = self.pool.height_flat[idx], self.pool.mat_flat[idx]
        return out_h, out_m

    # --- rendering ---------------------------------------------------------------------------
    def render_satellite(self, xmin: float, ymin: float, xmax: float, ymax: float, px: int,
                         cfg: SatelliteConfig | None = None) -> np.ndarray:
        """North-up satellite image ``(px, px, 3)`` uint8 of the box (row 0 = north)."""
        return render_satellite(self.pool, xmin, ymin, xmax, ymax, int(px),
                                cfg or self.satellite_cfg, self.max_height_m)

    def render_ground(self, x: float, y: float, yaw: float,
                      camera: CameraConfig | None = None, key: int = 0) -> np.ndarray:
        """Camera image ``(H, W, 3)`` uint8 at ``(x, y)`` looking along ENU ``yaw`` (rad)."""
        cam = camera or self.camera_cfg
        self._check_inside(x, y)
        return render_view(self.pool, float(x), float(y), float(yaw), cam, key)

    def render_panorama(self, x: float, y: float, camera: CameraConfig | None = None,
                        key: int = 0) -> np.ndarray:
        """North-aligned equirectangular panorama ``(H, W, 3)`` uint8 (north = centre column)."""
        cam = camera or panorama_camera()
        if cam.model != 'equirect':
            raise SimError('render_panorama needs a camera with model "equirect"')
        self._check_inside(x, y)
        return render_view(self.pool, float(x), float(y), 0.0, cam, key)

    def camera_matrix(self, camera: CameraConfig | None = None) -> np.ndarray:
        """Intrinsics ``K (3, 3)`` of the (default) pinhole camera."""
        return camera_matrix(camera or self.camera_cfg)

    def _check_inside(self, x: float, y: float) -> None:
        xmin, ymin, xmax, ymax = self.bounds
        if not (xmin <= x <= xmax and ymin <= y <= ymax):
            raise GeometryError(f'camera position ({x:.1f}, {y:.1f}) is outside the world '
                                f'bounds {self.bounds}')
