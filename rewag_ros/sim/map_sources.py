"""
Simulator worlds as map sources: a world as a tile-DB imagery source and its roads as a road map.

The map builders (`rewag_ros.maps.tile_db_builder`, `rewag_ros.maps.drivable`) know only the
source protocol; these adapters are what the simulator hands them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import yaml

from rewag_ros.base.config import config_hash
from rewag_ros.base.errors import DatabaseError, RewagError
from rewag_ros.maps.drivable import DrivableConfig, DrivableMap, from_segments
from rewag_ros.sim.roads import RoadNetwork
from rewag_ros.sim.world import ROADS_FILE, WORLD_FILE, World


class WorldSource:
    """Adapter giving a simulator `World` (loaded from ``directory``) a `describe()`."""

    def __init__(self, directory: str | Path):
        self.directory = Path(directory)
        self.world = World.load(self.directory)
        self.bounds = self.world.bounds
        self.geo_origin = self.world.geo_origin

    def render_satellite(self, xmin: float, ymin: float, xmax: float, ymax: float,
                         px: int) -> np.ndarray:
        """North-up ``(px, px, 3)`` uint8 satellite view of the box."""
        return self.world.render_satellite(xmin, ymin, xmax, ymax, px)

    def describe(self) -> dict:
        """Source metadata for ``db.yaml``."""
        cfg = self.world.cfg
        return {'type': 'world', 'path': str(self.directory.resolve()), 'kind': cfg.kind,
                'seed': int(cfg.seed), 'size_km': float(cfg.size_km),
                'world_config_hash': config_hash(cfg), 'bounds': list(self.bounds)}


def world_drivable(world_dir: str | Path,
                   bounds: tuple[float, float, float, float] | None = None,
                   cfg: DrivableConfig | None = None) -> tuple[DrivableMap, dict]:
    """Drivable map of a simulator world's road graph (+ a source description for the YAML)."""
    # The stored graph is read directly: regenerating a city-scale world just for its roads
    # takes minutes.
    world_dir = Path(world_dir)
    try:
        meta = yaml.safe_load((world_dir / WORLD_FILE).read_text()) or {}
        net = RoadNetwork.load(world_dir / ROADS_FILE)
        world_bounds = tuple(float(v) for v in meta['bounds'])
    except (OSError, KeyError, TypeError, ValueError, RewagError) as exc:
        raise DatabaseError(f'{world_dir}: no usable world roads ({exc}); give a world made '
                            f'by `rewag sim world`') from exc
    a, b = net.segments()
    m = from_segments(a, b, 0.5 * net.edge_width_m, bounds or world_bounds,
                      cfg or DrivableConfig())
    return m, {'type': 'world', 'path': str(world_dir.resolve()),
               'road_edges': int(net.num_edges)}
