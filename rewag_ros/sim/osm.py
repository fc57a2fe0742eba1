"""
OpenStreetMap import: any ``.osm.pbf`` -> a georeferenced 2.5D world (via pyrosm, offline).

Buildings get their ``height`` tag, else ``building:levels`` x level height, else a height sampled
deterministically from the OSM id; highways are mapped to the five road classes; landuse,
natural and leisure areas become grass/forest/water/parking surfaces; ``natural=tree`` nodes and
``tree_row`` ways become tree crowns. Coordinates are projected with `LocalTangentPlane` at the
centre of the data's bounding box (kept as the world's geodetic origin).
"""

from __future__ import annotations

import itertools
import re
from pathlib import Path

import numpy as np

from rewag_ros.base.config import replace
from rewag_ros.base.errors import SimError
from rewag_ros.base.geodesy import LocalTangentPlane
from rewag_ros.io.osm import HIGHWAY_CLASS, ROAD_CLASS_WIDTH_M, line_parts, tag_column
from rewag_ros.sim import materials as M
from rewag_ros.sim.config import WorldConfig
from rewag_ros.sim.hashing import hash_uniform
from rewag_ros.sim.osm_raster import OsmFeatures, OsmRasterizer
from rewag_ros.sim.roads import RoadNetwork, largest_component

AREA_MATERIAL = {
    'grass': M.GRASS, 'park': M.GRASS, 'meadow': M.GRASS, 'garden': M.GRASS,
    'recreation_ground': M.GRASS, 'village_green': M.GRASS, 'cemetery': M.GRASS,
    'forest': M.GRASS, 'wood': M.GRASS, 'scrub': M.GRASS, 'heath': M.GRASS,
    'grassland': M.GRASS, 'playground': M.SAND, 'pitch': M.GRASS, 'farmland': M.DIRT,
    'construction': M.DIRT, 'brownfield': M.DIRT, 'sand': M.SAND, 'beach': M.SAND,
    'water': M.WATER, 'basin': M.WATER, 'reservoir': M.WATER, 'pond': M.WATER,
    'bay': M.WATER, 'wetland': M.GRASS, 'parking': M.PARKING,
}
WOODED = {'forest', 'wood'}


def _parse_height(v) -> float:
    if v is None or (isinstance(v, float) and np.isnan(v)):
        return np.nan
    m = re.match(r'\s*([0-9]+(?:\.[0-9]+)?)', str(v))
    return float(m.group(1)) if m else np.nan


def _rings(geom) -> list[tuple[np.ndarray, bool]]:
    """(lon/lat ring (K, 2), is_hole) of a Polygon or MultiPolygon."""
    polys = list(geom.geoms) if geom.geom_type == 'MultiPolygon' else [geom]
    out = []
    for p in polys:
        if p.geom_type != 'Polygon' or p.is_empty:
            continue
        out.append((np.asarray(p.exterior.coords)[:, :2], False))
        out += [(np.asarray(r.coords)[:, :2], True) for r in p.interiors]
    return out


def read_osm(cfg: WorldConfig) -> tuple[OsmFeatures, RoadNetwork, tuple[float, float]]:
    """Read ``cfg.osm_file`` -> (features, road graph, (lat0, lon0)) in a local ENU frame."""
    import warnings

    import pyrosm
    if not cfg.osm_file or not Path(cfg.osm_file).is_file():
        raise SimError(f'OSM file {cfg.osm_file!r} does not exist (pass --osm FILE.osm.pbf)')
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        osm = pyrosm.OSM(str(cfg.osm_file), bounding_box=list(cfg.osm.bbox)
                         if cfg.osm.bbox else None)
        roads = osm.get_network(network_type='driving')
        buildings = osm.get_buildings()
        areas = [osm.get_landuse(), osm.get_natural(),
                 osm.get_data_by_custom_criteria(
                     {'leisure': ['park', 'garden', 'playground', 'pitch'],
                      'amenity': ['parking']}, filter_type='keep', keep_nodes=False)]
    if roads is None or len(roads) == 0:
        raise SimError(f'{cfg.osm_file}: no drivable highways found')
    lon0, lat0, lon1, lat1 = roads.total_bounds
    origin = (0.5 * (lat0 + lat1), 0.5 * (lon0 + lon1))
    ltp = LocalTangentPlane(*origin)

    def enu(ll: np.ndarray) -> np.ndarray:
        e, n, _ = ltp.to_enu(ll[:, 1], ll[:, 0])
        return np.stack([e, n], 1)

    feats = OsmFeatures.builder()
    # --- buildings --------------------------------------------------------------------------
    o = cfg.osm
    if buildings is not None:
        ids = np.asarray(buildings['id'], dtype=np.int64)
        for geom, bid, h, lv in zip(buildings.geometry, ids, tag_column(buildings, 'height'),
                                    tag_column(buildings, 'building:levels')):
            if geom is None:
                continue
            height = _parse_height(h)
            if not np.isfinite(height):
                levels = _parse_height(lv)
                jit = 1.0 + o.sampled_height_jitter * (2 * hash_uniform(cfg.seed, 50, bid) - 1)
                levels = levels if np.isfinite(levels) else max(1.0, o.default_levels * jit)
                height = levels * o.level_height_m + 1.0
            rings = [(enu(r), hole) for r, hole in _rings(geom)]
            feats.add_building(rings, float(np.clip(height, 2.5, 400.0)), int(bid))
    # --- areas ------------------------------------------------------------------------------
    for df in areas:
        if df is None or len(df) == 0:
            continue
        for geom, *tags in zip(df.geometry, *(tag_column(df, k) for k in
                                              ('landuse', 'natural', 'leisure', 'amenity'))):
            if geom is None:
                continue
            kind = next((t for t in tags if isinstance(t, str)), None)
            if kind in ('tree', 'tree_row') and geom.geom_type in ('Point', 'LineString'):
                for line in ([np.asarray(geom.coords)[:, :2]] if geom.geom_type == 'Point'
                             else line_parts(geom)):
                    feats.add_tree_line(enu(line))
                continue
            if kind not in AREA_MATERIAL or not geom.geom_type.endswith('Polygon'):
                continue
            rings = [(enu(r), hole) for r, hole in _rings(geom)]
            feats.add_area(rings, AREA_MATERIAL[kind], kind in WOODED)
    # --- roads ------------------------------------------------------------------------------
    key_to_node: dict[tuple[int, int], int] = {}
    nodes, edges, cls = [], [], []
    for geom, hw in zip(roads.geometry, roads['highway']):
        base = str(hw).replace('_link', '')
        c = HIGHWAY_CLASS.get(base, 4)
        for line in line_parts(geom):
            xy = enu(line)
            ids = []
            for p in xy:
                k = (round(p[0] * 100), round(p[1] * 100))
                if k not in key_to_node:
                    key_to_node[k] = len(nodes)
                    nodes.append(p)
                ids.append(key_to_node[k])
            for a, b in itertools.pairwise(ids):
                if a != b:
                    edges.append((a, b))
                    cls.append(c)
    cls = np.array(cls, np.int64)
    net = RoadNetwork(np.array(nodes), np.array(edges, np.int64), cls, ROAD_CLASS_WIDTH_M[cls])
    return feats.build(), net, origin


def _finish(cfg: WorldConfig, feats: OsmFeatures, net: RoadNetwork, origin) -> tuple:
    """`World` constructor arguments ``(cfg, source, roads, bounds, max_height_m)``."""
    xy = np.concatenate([net.nodes, feats.ring_xy]) if len(feats.ring_xy) else net.nodes
    lo, hi = xy.min(0), xy.max(0)
    area_km2 = float(np.prod(hi - lo)) / 1e6
    if area_km2 > cfg.osm.max_area_km2:
        raise SimError(f'OSM extent {area_km2:.0f} km^2 exceeds osm.max_area_km2 = '
                       f'{cfg.osm.max_area_km2}; crop it with osm.bbox')
    cfg = replace(cfg, geo_origin=[float(origin[0]), float(origin[1])])
    bounds = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
    src = OsmRasterizer(feats, net, cfg.seed)
    return (cfg, src, largest_component(net), bounds,
            float(max(feats.height.max(initial=0.0), 10.0)) + 5.0)


def osm_world(cfg: WorldConfig) -> tuple:
    """`World` arguments for the OpenStreetMap extract ``cfg.osm_file``."""
    feats, net, origin = read_osm(cfg)
    return _finish(cfg, feats, net, origin)


def load_osm_world(cfg: WorldConfig, features_path: Path, meta: dict) -> tuple:
    """`World` arguments of a saved OSM world: its ``features.npz`` (no pbf needed)."""
    feats, net = OsmFeatures.load(features_path)
    return _finish(cfg, feats, net, tuple(meta['geo_origin']))
