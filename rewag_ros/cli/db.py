"""``rewag db``: build and inspect satellite tile databases, add a drivable-area map."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = ('tile databases: build (embed a GeoTIFF or a simulator world), drivable (add a road '
        'prior), info')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``build``, ``drivable`` and ``info``."""
    sub = parser.add_subparsers(dest='db_command', metavar='ACTION', required=True)
    b = sub.add_parser('build', help='cut a GeoTIFF or world into tiles and embed them')
    b.add_argument('--weights', type=Path, nargs='+', required=True,
                   help='model weights (.safetensors); several (with as many --out) render the '
                        'footprints once and embed them with each model')
    src = b.add_mutually_exclusive_group(required=True)
    src.add_argument('--imagery', type=Path, help='GeoTIFF in any CRS (1, 3 or 4 bands)')
    src.add_argument('--world', type=Path, help='simulator world directory')
    b.add_argument('--tile-size-m', type=float, default=60.0)
    b.add_argument('--out', type=Path, nargs='+', required=True,
                   help='database directory to write (one per --weights)')
    b.add_argument('--batch-size', type=int, default=32)
    b.add_argument('--bounds', type=float, nargs=4, metavar=('XMIN', 'YMIN', 'XMAX', 'YMAX'),
                   help='sub-area in map-frame metres (default: the whole source)')
    b.add_argument('--origin', type=float, nargs=2, metavar=('LAT', 'LON'),
                   help='geodetic origin of the local frame for --imagery (default: centre)')
    b.add_argument('--config', type=Path, help='YAML with DbBuildConfig overrides')
    b.add_argument('--threads', type=int, default=0, help='torch threads (0: default)')
    b.add_argument('--workers', type=int, default=None,
                   help='processes rendering satellite blocks in parallel (default: config, 1)')
    d = sub.add_parser('drivable', help='add a drivable-area map (road prior) to database(s)')
    roads = d.add_mutually_exclusive_group(required=True)
    roads.add_argument('--world', type=Path, help='simulator world (its road graph)')
    roads.add_argument('--osm', type=Path,
                       help='OpenStreetMap .osm.pbf extract covering the DB (its driving roads, '
                            'placed with the DB\'s geodetic origin)')
    d.add_argument('--db', type=Path, nargs='+', required=True, help='database folder(s)')
    d.add_argument('--config', type=Path, help='YAML with DrivableConfig overrides')
    i = sub.add_parser('info', help='print a database\'s metadata summary')
    i.add_argument('db', type=Path)


def run(ns: argparse.Namespace) -> int:
    """Dispatch ``build`` / ``drivable`` / ``info``."""
    from rewag_ros.base.config import load_config, replace
    from rewag_ros.base.errors import DatabaseError
    from rewag_ros.maps import drivable, tile_db, tile_db_builder
    if ns.db_command == 'drivable':
        dcfg = load_config(drivable.DrivableConfig, ns.config)
        maps: dict = {}              # DBs of one world share bounds: rasterise once per extent
        for path in ns.db:
            db = tile_db.TileDatabase.open(path)
            key = (db.bounds, db.geo_origin)
            if key not in maps:
                if ns.world is not None:
                    from rewag_ros.sim.map_sources import world_drivable
                    maps[key] = world_drivable(ns.world, db.bounds, dcfg)
                elif db.geo_origin is None:
                    raise DatabaseError(f'{path}: the DB has no geodetic origin, so OSM roads '
                                        f'cannot be placed in it; use --world')
                else:
                    maps[key] = drivable.from_osm(ns.osm, db.geo_origin, db.bounds, dcfg)
            m, source = maps[key]
            out = m.save(path, dcfg, source)
            print(f'wrote {out}: {m.mask.shape[1]}x{m.mask.shape[0]} cells of {m.mpp} m, '
                  f'{100 * m.fraction:.1f} % drivable')
        return 0
    if ns.db_command == 'info':
        db = tile_db.TileDatabase.open(ns.db)
        m = db.meta
        print(f'{ns.db}: {db.grid.nx}x{db.grid.ny} tiles of {db.tile_size_m} m '
              f'({db.num_tiles} tiles, {int(db.valid.sum())} valid), bounds {db.bounds}')
        print(f'frame: {m["frame"]["kind"]} origin {m["frame"]["geo_origin"]}')
        print(f'model: {m["model"]["identity"]} ({m["model"]["variant"]}, '
              f'{m["model"]["backbone"]}), weights {m["model"]["weights"]}')
        print(f'source: {m["source"]}')
        print(f'build: {m["build"].get("seconds", float("nan")):.1f} s, '
              f'{m["build"].get("tiles_per_second", float("nan")):.1f} tiles/s, '
              f'{m["build"]["bytes_embeddings"] / 2 ** 20:.1f} MB embeddings')
        return 0
    if ns.threads:
        import torch
        torch.set_num_threads(ns.threads)
    cfg = load_config(tile_db_builder.DbBuildConfig, ns.config)
    cfg = replace(cfg, tile_size_m=ns.tile_size_m, batch_size=ns.batch_size,
                  bounds=None if ns.bounds is None else list(ns.bounds))
    if ns.workers is not None:
        cfg = replace(cfg, workers=ns.workers)
    _build(cfg, ns)
    for path in ns.out:
        db = tile_db.TileDatabase.open(path)
        b = db.meta['build']
        print(f'wrote {path}: {db.grid.nx}x{db.grid.ny} tiles, {b["tiles_per_second"]:.1f} '
              f'tiles/s, {b["bytes_embeddings"] / 2 ** 20:.2f} MB')
    return 0


def _build(cfg, ns: argparse.Namespace) -> None:
    """Open the one imagery source given (GeoTIFF or simulator world) and build from it."""
    from rewag_ros.base.errors import DatabaseError
    from rewag_ros.maps import tile_db_builder
    if (ns.imagery is None) == (ns.world is None):
        raise DatabaseError('give exactly one source: a GeoTIFF (--imagery) or a world (--world)')
    if ns.world is not None:
        from rewag_ros.sim.map_sources import WorldSource
        tile_db_builder.main(cfg, list(ns.weights), list(ns.out), WorldSource(ns.world))
        return
    from rewag_ros.io.imagery import GeoRaster
    origin = None if ns.origin is None else tuple(ns.origin)
    with GeoRaster(ns.imagery, origin=origin) as src:
        tile_db_builder.main(cfg, list(ns.weights), list(ns.out), src)
