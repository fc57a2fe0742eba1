"""``rewag db``: build and inspect satellite tile databases, add a drivable-area map."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = ('tile databases: build (embed a GeoTIFF or a simulator world), drivable (add a road '
        'prior), field (add a warp-field map), info')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``build``, ``drivable``, ``field``, ``info`` (config flags only when given)."""
    from rewag_ros.cli.options import add_config, option
    from rewag_ros.maps.drivable import DrivableConfig
    from rewag_ros.maps.field_map import FieldMapConfig
    from rewag_ros.maps.tile_db_builder import DbBuildConfig as C
    sub = parser.add_subparsers(dest='db_command', metavar='ACTION', required=True)
    b = sub.add_parser('build', help='cut a GeoTIFF or world into tiles and embed them')
    b.add_argument('--weights', type=Path, nargs='+', required=True,
                   help='model weights (.safetensors); several (with as many --out) render the '
                        'footprints once and embed them with each model')
    src = b.add_mutually_exclusive_group(required=True)
    src.add_argument('--imagery', type=Path, nargs='+',
                     help='GeoTIFF in any CRS (1, 3 or 4 bands), a .vrt, or several GeoTIFFs '
                          'sharing a CRS and pixel size (mosaicked into one DB)')
    src.add_argument('--world', type=Path, help='simulator world directory')
    option(b, '--tile-size-m', C, 'tile_size_m')
    b.add_argument('--out', type=Path, nargs='+', required=True,
                   help='database directory to write (one per --weights)')
    option(b, '--batch-size', C, 'batch_size')
    option(b, '--bounds', C, 'bounds', metavar=('XMIN', 'YMIN', 'XMAX', 'YMAX'))
    b.add_argument('--origin', type=float, nargs=2, metavar=('LAT', 'LON'),
                   help='geodetic origin of the local frame for --imagery (default: centre)')
    option(b, '--bands', C, 'bands', type=_band_list, nargs=None, metavar='R,G,B',
           help='1-based imagery bands for red, green, blue (or one band: gray); none: by '
                'colour interpretation, else 1,2,3')
    option(b, '--allow-upsample', C, 'allow_upsample', action='store_true',
           help="build even from imagery coarser than the model's m/px by more than "
                'max_upsample (default 2x), with a warning')
    add_config(b, C)
    b.add_argument('--threads', type=int, default=0, help='torch threads (0: default)')
    option(b, '--workers', C, 'workers')
    d = sub.add_parser('drivable', help='add a drivable-area map (road prior) to database(s)')
    roads = d.add_mutually_exclusive_group(required=True)
    roads.add_argument('--world', type=Path, help='simulator world (its road graph)')
    roads.add_argument('--osm', type=Path,
                       help='OpenStreetMap .osm.pbf extract covering the DB (its driving roads, '
                            'placed with the DB\'s geodetic origin)')
    d.add_argument('--db', type=Path, nargs='+', required=True, help='database folder(s)')
    add_config(d, DrivableConfig)
    f = sub.add_parser('field', help='add a field map (a warp field tabulated over the DB\'s '
                                     'area) to a database, for warp-field weights')
    f.add_argument('--weights', type=Path, required=True,
                   help='warp field (.safetensors, `rewag warp-field train`)')
    f.add_argument('--db', type=Path, required=True, help='database folder')
    fsrc = f.add_mutually_exclusive_group(required=True)
    fsrc.add_argument('--imagery', type=Path, nargs='+',
                      help='the GeoTIFF(s) the database was built from')
    fsrc.add_argument('--world', type=Path, help='the simulator world it was built from')
    f.add_argument('--threads', type=int, default=0, help='torch threads (0: default)')
    option(f, '--max-side-m', FieldMapConfig, 'max_side_m')
    option(f, '--workers', FieldMapConfig, 'workers')
    option(f, '--camera-height-m', FieldMapConfig, 'table.camera_height_m')
    option(f, '--basis-dims', FieldMapConfig, 'table.basis_dims')
    option(f, '--aerial-precision', FieldMapConfig, 'table.aerial_precision')
    add_config(f, FieldMapConfig)
    i = sub.add_parser('info', help='print a database\'s metadata summary')
    i.add_argument('db', type=Path)


def run(ns: argparse.Namespace) -> int:
    """Dispatch ``build`` / ``drivable`` / ``field`` / ``info``."""
    from rewag_ros.base.errors import DatabaseError
    from rewag_ros.maps import drivable, tile_db
    if ns.db_command == 'drivable':
        dcfg = resolve_config(ns)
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
    if ns.db_command == 'field':
        return _field(ns)
    if ns.db_command == 'info':
        db = tile_db.TileDatabase.open(ns.db)
        m = db.meta
        print(f'{ns.db}: {db.grid.nx}x{db.grid.ny} tiles of {db.tile_size_m} m '
              f'({db.num_tiles} tiles, {int(db.valid.sum())} valid), bounds {db.bounds}')
        print(f'frame: {m["frame"]["kind"]} origin {m["frame"]["geo_origin"]}')
        print(f'model: {m["model"]["identity"]} ({m["model"]["variant"]}, '
              f'{m["model"]["backbone"]}), weights {m["model"]["weights"]}')
        print(f'source: {m["source"]}')
        if 'band_interp' in m['source']:
            s = m['source']
            print(f'bands: {", ".join(map(str, s["bands"]))} ({", ".join(s["band_interp"])}) of '
                  f'{s["band_count"]} ({", ".join(s["all_band_interp"])})')
        _field_info(ns.db)
        print(f'build: {m["build"].get("seconds", float("nan")):.1f} s, '
              f'{m["build"].get("tiles_per_second", float("nan")):.1f} tiles/s, '
              f'{m["build"]["bytes_embeddings"] / 2 ** 20:.1f} MB embeddings')
        return 0
    if ns.threads:
        import torch
        torch.set_num_threads(ns.threads)
    _build(resolve_config(ns), ns)
    for path in ns.out:
        db = tile_db.TileDatabase.open(path)
        b = db.meta['build']
        print(f'wrote {path}: {db.grid.nx}x{db.grid.ny} tiles, {b["tiles_per_second"]:.1f} '
              f'tiles/s, {b["bytes_embeddings"] / 2 ** 20:.2f} MB')
    if ns.imagery is not None:
        # the shipped network learnt the simulator's renderings: a real camera needs the field
        from rewag_ros.base.paths import default_paths
        files = ' '.join(str(p) for p in ns.imagery)
        print(f"for real camera frames, add the warp field's map (the node then uses it): "
              f"rewag db field --weights {default_paths()['field']} --db {ns.out[0]} "
              f'--imagery {files}')
    return 0


def resolve_config(ns: argparse.Namespace):
    """Return the action's config (build, drivable or field map): defaults < YAML < flags."""
    from rewag_ros.cli.options import resolve
    from rewag_ros.maps import drivable, field_map, tile_db_builder
    cls = {'drivable': drivable.DrivableConfig,
           'field': field_map.FieldMapConfig}.get(ns.db_command, tile_db_builder.DbBuildConfig)
    return resolve(cls, ns)


def _field_info(db: Path) -> None:
    """Print the field map's summary (from its metadata only), or that there is none."""
    import json

    from safetensors import safe_open

    from rewag_ros.maps.field_map import FILE_NAME
    path = db / FILE_NAME
    if not path.is_file():
        print('field map: none (add one for warp-field weights with `rewag db field`)')
        return
    with safe_open(str(path), framework='pt') as f:
        meta = f.metadata() or {}
        imagery = 'aerial' in f.keys()  # noqa: SIM118 - a safetensors handle, not a dict
    table = json.loads(meta.get('table_config', '{}'))
    basis = table.get('basis_dims') or 0
    print(f'field map: {meta.get("identity", "?")}, {meta.get("side_px", "?")} px square, '
          f'{path.stat().st_size / 2 ** 20:.0f} MB, storage {table.get("storage", "?")}, '
          + (f'on a {basis}-dim basis, ' if basis else '')
          + ('with imagery (mode check)' if imagery else
             'no imagery: rebuild it with `rewag db field` for the mode check'))


def _field(ns: argparse.Namespace) -> int:
    """Tabulate a warp field over the database's area from its imagery; save it there."""
    import time

    from rewag_ros.maps import tile_db, tile_db_builder
    from rewag_ros.maps.field_map import FILE_NAME, FieldMap
    from rewag_ros.model.warp_field import load_field
    if ns.threads:
        import torch
        torch.set_num_threads(ns.threads)
    cfg = resolve_config(ns)
    db = tile_db.TileDatabase.open(ns.db)
    field = load_field(ns.weights)
    t0 = time.perf_counter()
    if ns.world is not None:
        from rewag_ros.sim.map_sources import WorldSource
        fmap = FieldMap.build(field, WorldSource(ns.world), db.bounds, cfg, ns.db, True)
    else:
        origin, bands = db.geo_origin, db.meta['source'].get('bands')
        # the bands and origin the database was built with, so the map lines up with its tiles
        build = tile_db_builder.DbBuildConfig(bands=None if bands is None else tuple(bands))
        with tile_db_builder.open_imagery(list(ns.imagery), build,
                                          None if origin is None else tuple(origin)) as src:
            fmap = FieldMap.build(field, src, db.bounds, cfg, ns.db, True)
    out = Path(ns.db) / FILE_NAME
    print(f'wrote {out}: {fmap.table.side} px square at {field.cfg.aerial_mpp} m/px, '
          f'{out.stat().st_size / 2 ** 20:.0f} MB, {time.perf_counter() - t0:.1f} s')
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
    origin = None if ns.origin is None else tuple(ns.origin)
    with tile_db_builder.open_imagery(list(ns.imagery), cfg, origin) as src:
        tile_db_builder.main(cfg, list(ns.weights), list(ns.out), src)


def _band_list(text: str) -> list[int]:
    """Parse ``--bands 3,2,1`` (1-based band numbers)."""
    try:
        bands = [int(v) for v in text.split(',')]
    except ValueError:
        raise argparse.ArgumentTypeError(f'bands must be comma-separated band numbers such '
                                         f'as 3,2,1, got {text!r}') from None
    if len(bands) not in (1, 3) or min(bands) < 1:
        raise argparse.ArgumentTypeError(f'give 1 or 3 band numbers >= 1, got {text!r}')
    return bands
