"""``rewag sim world|pairs|drive|kidnap-bag``: a world, VIGOR pairs, a drive or kidnap bag."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = ('simulator: make a world (procedural or OSM), VIGOR pairs from it, a drive rosbag2, '
        'or a kidnap rosbag2 spliced from two drives')


def resolve_config(ns: argparse.Namespace):
    """Return the chosen action's config: defaults < ``--config`` YAML < the flags given."""
    from rewag_ros.cli.options import resolve
    if ns.sim_command == 'world':
        extra = {}
        if ns.osm:
            extra = {'kind': 'osm', 'osm_file': str(Path(ns.osm).resolve())}
        return resolve(_world_config(), ns, extra)
    return resolve(_pairs_config() if ns.sim_command == 'pairs' else _drive_config(), ns)


def _world_config():
    from rewag_ros.sim.config import WorldConfig
    return WorldConfig


def _pairs_config():
    from rewag_ros.sim.config import PairsConfig
    return PairsConfig


def _drive_config():
    from rewag_ros.sim.drive import DriveConfig
    return DriveConfig


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``world``, ``pairs``, ``drive`` and ``kidnap-bag`` (config flags when given)."""
    from rewag_ros.cli.options import add_config, option
    W, P, D = _world_config(), _pairs_config(), _drive_config()
    sub = parser.add_subparsers(dest='sim_command', metavar='WHAT', required=True)
    w = sub.add_parser('world', help='make a world directory (+ GeoTIFF when small enough)')
    src = w.add_mutually_exclusive_group()
    option(src, '--size-km', W, 'size_km', help='procedural city side (km)')
    src.add_argument('--osm', default=None, help='OpenStreetMap extract (.osm.pbf) to import')
    option(w, '--seed', W, 'seed', help='world seed')
    add_config(w, W)
    w.add_argument('--out', required=True, help='world directory to write')
    w.add_argument('--geotiff-mpp', type=float, default=0.5, help='GeoTIFF resolution (m/px)')
    w.add_argument('--geotiff-max-km', type=float, default=2.0,
                   help='write satellite.tif only if the world side is at most this (0: never)')
    w.set_defaults(_sim=_run_world)
    p = sub.add_parser('pairs', help='write VIGOR-layout panorama/satellite training pairs')
    p.add_argument('--world', required=True, help='world directory')
    option(p, '--count', P, 'count', help='number of panoramas')
    option(p, '--seed', P, 'seed', help='sampling seed')
    option(p, '--city', P, 'city', help='city name (none: Sim<world seed>)')
    add_config(p, P)
    p.add_argument('--out', required=True, help='data root to write')
    p.set_defaults(_sim=_run_pairs)
    d = sub.add_parser('drive', help='drive a random route and record a rosbag2')
    d.add_argument('--world', required=True, help='world directory')
    option(d, '--seed', D, 'seed', help='route/noise seed')
    option(d, '--length-m', D, 'length_m', help='route length (m)')
    option(d, '--storage', D, 'storage', help='bag storage')
    option(d, '--style', D, 'style',
           help="topics and sensors: raw (the simulator's own, default) or robot (a real "
                "robot's: JPEG CompressedImage, distorted wide camera, magnetometer, "
                'noisy /gps/fix, /tf_static camera mount)')
    add_config(d, D)
    d.add_argument('--out', required=True, help='bag directory to write')
    d.set_defaults(_sim=_run_drive)
    k = sub.add_parser('kidnap-bag', help="splice drive A's start and drive B into one bag "
                       '(B re-timed to continue; odometry continues, ground truth jumps)')
    k.add_argument('--bag', nargs=2, required=True, metavar=('A', 'B'),
                   help='the two drive bags (same topics), e.g. of two places of one world')
    cut = k.add_mutually_exclusive_group(required=True)
    cut.add_argument('--switch-s', type=float, default=None, metavar='SEC',
                     help="keep A's messages up to this many seconds after its start")
    cut.add_argument('--switch-frames', type=int, default=None, metavar='N',
                     help="keep A's messages up to its N-th image")
    k.add_argument('--odom-topic', default='', help='odometry topic (default: auto)')
    k.add_argument('--out', required=True, help='bag directory to write')
    k.set_defaults(_sim=_run_kidnap_bag)


def _run_world(ns: argparse.Namespace) -> int:
    from rewag_ros.sim.geotiff import write_world_geotiff
    from rewag_ros.sim.world import World
    cfg = resolve_config(ns)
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
    from rewag_ros.sim.pairs import main
    cfg = resolve_config(ns)
    print(f'pairs: {main(cfg, Path(ns.world), Path(ns.out))}')
    return 0


def _run_drive(ns: argparse.Namespace) -> int:
    from rewag_ros.sim.drive import main
    cfg = resolve_config(ns)
    print(f'bag: {main(cfg, Path(ns.world), Path(ns.out))}')
    return 0


def _run_kidnap_bag(ns: argparse.Namespace) -> int:
    from rewag_ros.io.bag_splice import splice_kidnap
    info = splice_kidnap(ns.bag[0], ns.bag[1], ns.out, switch_s=ns.switch_s,
                         switch_frames=ns.switch_frames, odom_topic=ns.odom_topic)
    n_a = sum(a for a, _ in info.counts.values())
    n_b = sum(b for _, b in info.counts.values())
    print(f'bag: {info.path} ({n_a} messages of A, then {n_b} of B from t={info.switch_t:.3f} s; '
          f'odometry of B moved by {tuple(round(v, 3) for v in info.odom_transform)})')
    return 0


def run(ns: argparse.Namespace) -> int:
    """Run the chosen ``rewag sim`` subcommand."""
    return int(ns._sim(ns) or 0)
