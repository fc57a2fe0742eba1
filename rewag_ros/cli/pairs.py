"""``rewag pairs import``: real cross-view pairs (CVUSA, Dayton) -> the VIGOR layout."""

from __future__ import annotations

import argparse

HELP = 'import real cross-view pairs (CVUSA, Dayton) into the VIGOR layout'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register ``import``."""
    from rewag_ros.io.real_pairs import DEFAULT_MPP, READERS
    sub = parser.add_subparsers(dest='pairs_command', metavar='WHAT', required=True)
    p = sub.add_parser('import', help='convert a CVUSA/Dayton folder to a VIGOR-layout root')
    p.add_argument('--format', required=True, choices=sorted(READERS), help='source layout')
    p.add_argument('src', help='source folder (cvusa: ground/ + aerial/; dayton: the strips)')
    p.add_argument('--out', required=True, help='VIGOR-layout root to write (must not exist)')
    p.add_argument('--aerial-mpp', type=float, default=None,
                   help=f'metres per aerial pixel (default: {DEFAULT_MPP})')


def run(ns: argparse.Namespace) -> int:
    """Run ``rewag pairs import``."""
    from rewag_ros.io.real_pairs import import_pairs
    from rewag_ros.io.vigor import DatasetInfo, read_split
    out = import_pairs(ns.format, ns.src, ns.out, ns.aerial_mpp)
    info = DatasetInfo.read(out)
    for city in info.mpp:
        n = len(read_split(out / 'splits' / city / 'same_area_balanced_test.txt'))
        print(f'{city}: {n} pairs, aerial {info.sat_px[city]} px at {info.mpp[city]} m/px '
              f'({info.footprint_m(city):.0f} m) -> {out}')
    return 0
