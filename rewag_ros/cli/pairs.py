"""``rewag pairs import|warp``: real cross-view pairs, or pairs warped from aerial imagery."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = ('import real cross-view pairs (CVUSA, Dayton) into the VIGOR layout, or warp '
        'aerial imagery into training pairs')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``import`` and ``warp``."""
    from rewag_ros.cli.options import add_config, option
    from rewag_ros.io.real_pairs import CVUSA_HORIZON_DEG, DEFAULT_MPP, READERS
    from rewag_ros.sim.warped_pairs import WarpedPairsConfig as C
    sub = parser.add_subparsers(dest='pairs_command', metavar='WHAT', required=True)
    p = sub.add_parser('import', help='convert a CVUSA/Dayton folder to a VIGOR-layout root')
    p.add_argument('--format', required=True, choices=sorted(READERS), help='source layout')
    p.add_argument('src', help='source folder (cvusa: ground/ + aerial/; dayton: the strips)')
    p.add_argument('--out', required=True, help='VIGOR-layout root to write (must not exist)')
    p.add_argument('--aerial-mpp', type=float, default=None,
                   help=f'metres per aerial pixel (default: {DEFAULT_MPP})')
    p.add_argument('--horizon-deg', type=float, default=None,
                   help='cvusa: how far below the centre row of a ground band its horizon '
                        f'lies, in degrees (default: {CVUSA_HORIZON_DEG:.2f}, CVUSA\'s; 0: '
                        'centred)')
    w = sub.add_parser('warp', help='VIGOR pairs whose panoramas are the aerial imagery '
                       'warped to a camera on the ground (inverse perspective mapping)')
    w.add_argument('--imagery', nargs='+', required=True, type=Path,
                   help='GeoTIFFs (the largest centred square of each is used)')
    w.add_argument('--out', required=True, type=Path, help='VIGOR-layout root to write '
                   '(must not exist)')
    option(w, '--aerial-mpp', C, 'aerial_mpp')
    option(w, '--panoramas-per-tile', C, 'panoramas_per_tile')
    option(w, '--seed', C, 'seed')
    add_config(w, C)


def run(ns: argparse.Namespace) -> int:
    """Run ``rewag pairs import`` or ``rewag pairs warp``."""
    if ns.pairs_command == 'warp':
        return _warp(ns)
    from rewag_ros.io.real_pairs import import_pairs
    from rewag_ros.io.vigor import DatasetInfo, read_split
    out = import_pairs(ns.format, ns.src, ns.out, ns.aerial_mpp, ns.horizon_deg)
    info = DatasetInfo.read(out)
    for city in info.mpp:
        n = len(read_split(out / 'splits' / city / 'same_area_balanced_test.txt'))
        print(f'{city}: {n} pairs, aerial {info.sat_px[city]} px at {info.mpp[city]} m/px '
              f'({info.footprint_m(city):.0f} m) -> {out}')
    return 0


def _warp(ns: argparse.Namespace) -> int:
    from rewag_ros.cli.options import resolve
    from rewag_ros.cli.warp_field import read_square
    from rewag_ros.io.vigor import DatasetInfo
    from rewag_ros.sim.warped_pairs import WarpedPairsConfig, write_warped_pairs
    cfg = resolve(WarpedPairsConfig, ns)
    images = [(str(p), read_square(p, cfg.aerial_mpp, True)) for p in ns.imagery]
    out = write_warped_pairs(images, cfg, ns.out)
    info = DatasetInfo.read(out)
    n = sum(len((out / 'splits' / c / 'pano_label_balanced.txt').read_text().splitlines())
            for c in info.mpp)
    print(f'{len(info.mpp)} cities, {n} panoramas -> {out}')
    return 0
