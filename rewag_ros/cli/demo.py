"""``rewag demo``: world + tile DB + held-out drive, then geolocalizer and bag_player live."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = ('the bundled demo: play a held-out simulated drive into the geolocalizer node over '
        'loopback DDS, print the error vs ground truth, write a plot')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Demo options (defaults: the fixed-seed demo)."""
    parser.add_argument('--out', type=Path, default=Path('runs/demo'), help='output directory')
    parser.add_argument('--weights', default='', help='weights (default: the shipped model)')
    parser.add_argument('--length-m', type=float, default=1000.0, help='drive length')
    parser.add_argument('--particles', type=int, default=30000)
    parser.add_argument('--rate', type=float, default=1.0, help='bag playback speed')
    parser.add_argument('--init-std-m', type=float, default=-1.0,
                        help='Gaussian init around the true start with this std '
                             '(default < 0: uniform over the whole map)')
    parser.add_argument('--init-offset-m', type=float, default=0.0,
                        help='with --init-std-m: the Gaussian mean this far from the true start, '
                             'in a direction drawn from the filter seed (as rewag eval)')
    parser.add_argument('--config', default='',
                        help='YAML with a localizer: section (e.g. config/road_prior.yaml) '
                             'passed to the node as localizer.* parameters')
    parser.add_argument('--filter-seed', type=int, default=0, help='localizer.seed')
    parser.add_argument('--drive-seed', type=int, default=9001)
    parser.add_argument('--measurement-sigma', type=float, default=0.0,
                        help='> 0: override localizer.measurement_sigma')
    parser.add_argument('--data-dir', default='',
                        help='where world/ and db/ live (default: the package data/demo)')


def run(ns: argparse.Namespace) -> int:
    """Run the demo; 0 on success."""
    from rewag_ros.base.config import from_dict
    from rewag_ros.tools.demo import DemoConfig, main

    cfg = from_dict(DemoConfig, {'weights': ns.weights, 'drive_length_m': ns.length_m,
                                 'particles': ns.particles, 'rate': ns.rate,
                                 'init_std_m': ns.init_std_m, 'drive_seed': ns.drive_seed,
                                 'data_dir': ns.data_dir, 'init_offset_m': ns.init_offset_m,
                                 'localizer_config': ns.config, 'filter_seed': ns.filter_seed,
                                 'measurement_sigma': ns.measurement_sigma})
    main(cfg, ns.out)
    return 0
