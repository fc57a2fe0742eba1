"""``rewag sim world|pairs|drive``: make a world, VIGOR training pairs from it, or a drive bag."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = 'simulator: make a world (procedural or OSM), VIGOR pairs from it, or a drive rosbag2'


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(out.get(k) or {}, v) if isinstance(v, dict) else v
    return out


def _config(cls, path: str | None, overrides: dict):
    """Config ``cls`` from an optional YAML file with command-line ``overrides`` on top."""
    import yaml

    from rewag_ros.base.config import from_dict
    from rewag_ros.base.errors import ConfigError
    data: dict = {}
    if path:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f'config file {p} does not exist')
        data = yaml.safe_load(p.read_text()) or {}
        if not isinstance(data, dict):
            raise ConfigError(f'{p}: expected a mapping at the top level')
    return from_dict(cls, _merge(data, {k: v for k, v in overrides.items() if v is not None}))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``world``, ``pairs`` and ``drive``."""
    sub = parser.add_subparsers(dest='sim_command', metavar='WHAT', required=True)
    w = sub.add_parser('world', help='make a world directory (+ GeoTIFF when small enough)')
    src = w.add_mutually_exclusive_group()
    src.add_argument('--size-km', type=float, default=None, help='procedural city side (km)')
    src.add_argument('--osm', default=None, help='OpenStreetMap extract (.osm.pbf) to import')
    w.add_argument('--seed', type=int, default=None, help='world seed')
    w.add_argument('--config', default=None, help='WorldConfig YAML')
    w.add_argument('--out', required=True, help='world directory to write')
    w.add_argument('--geotiff-mpp', type=float, default=0.5, help='GeoTIFF resolution (m/px)')
    w.add_argument('--geotiff-max-km', type=float, default=2.0,
                   help='write satellite.tif only if the world side is at most this (0: never)')
    w.set_defaults(_sim=_run_world)
    p = sub.add_parser('pairs', help='write VIGOR-layout panorama/satellite training pairs')
    p.add_argument('--world', required=True, help='world directory')
    p.add_argument('--count', type=int, default=None, help='number of panoramas')
    p.add_argument('--seed', type=int, default=None, help='sampling seed')
    p.add_argument('--city', default=None, help='city name (default Sim<world seed>)')
    p.add_argument('--config', default=None, help='PairsConfig YAML')
    p.add_argument('--out', required=True, help='data root to write')
    p.set_defaults(_sim=_run_pairs)
    d = sub.add_parser('drive', help='drive a random route and record a rosbag2')
    d.add_argument('--world', required=True, help='world directory')
    d.add_argument('--seed', type=int, default=None, help='route/noise seed')
    d.add_argument('--length-m', type=float, default=None, help='route length (m)')
    d.add_argument('--storage', choices=['mcap', 'sqlite3'], default=None, help='bag storage')
    d.add_argument('--config', default=None, help='DriveConfig YAML')
    d.add_argument('--out', required=True, help='bag directory to write')
    d.set_defaults(_sim=_run_drive)


def _run_world(ns: argparse.Namespace) -> int:
    from rewag_ros.sim.config import WorldConfig
    from rewag_ros.sim.geotiff import write_world_geotiff
    from rewag_ros.sim.world import World
    over = {'seed': ns.seed, 'size_km': ns.size_km}
    if ns.osm:
        over.update(kind='osm', osm_file=str(Path(ns.osm).resolve()))
    cfg = _config(WorldConfig, ns.config, over)
    world = World.create(cfg)
    out = world.save(ns.out)
    xmin, ymin, xmax, ymax = world.bounds
    side_km = max(xmax - xmin, ymax - ymin) / 1000.0
    print(f'world: {out} ({side_km:.2f} km, {world.road_network().num_edges} road edges, '
          f'origin {world.geo_origin})')
    if 0 < side_km <= ns.geotiff_max_km:
        tif = write_world_geotiff(world, out / 'satellite.tif', ns.geotiff_mpp)
        print(f'geotiff: {tif}')
    return 0


def _run_pairs(ns: argparse.Namespace) -> int:
    from rewag_ros.sim.config import PairsConfig
    from rewag_ros.sim.pairs import main
    cfg = _config(PairsConfig, ns.config, {'count': ns.count, 'seed': ns.seed, 'city': ns.city})
    print(f'pairs: {main(cfg, Path(ns.world), Path(ns.out))}')
    return 0


def _run_drive(ns: argparse.Namespace) -> int:
    from rewag_ros.sim.drive import (  # written by the drive helper; lazy
        DriveConfig,
        main,
    )
    cfg = _config(DriveConfig, ns.config,
                  {'seed': ns.seed, 'length_m': ns.length_m, 'storage': ns.storage})
    print(f'bag: {main(cfg, Path(ns.world), Path(ns.out))}')
    return 0


def run(ns: argparse.Namespace) -> int:
    """Run the chosen ``rewag sim`` subcommand."""
    return int(ns._sim(ns) or 0)
