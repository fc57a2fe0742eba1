"""``rewag demo``: world + tile DB + held-out drive, then geolocalizer and bag_player live."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = ('the bundled demo: play a held-out simulated drive into the geolocalizer node over '
        'loopback DDS, print the error vs ground truth, write a plot')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Demo options: `DemoConfig` fields, each set only when given (defaults: the fixed demo)."""
    from rewag_ros.cli.options import option
    from rewag_ros.tools.demo import DemoConfig as C
    parser.add_argument('--out', type=Path, default=Path('runs/demo'), help='output directory')
    option(parser, '--weights', C, 'weights')
    option(parser, '--length-m', C, 'drive_length_m')
    option(parser, '--style', C, 'style')
    option(parser, '--particles', C, 'particles')
    option(parser, '--rate', C, 'rate')
    option(parser, '--init-std-m', C, 'init_std_m')
    option(parser, '--init-offset-m', C, 'init_offset_m')
    option(parser, '--config', C, 'localizer_config', metavar='YAML')
    option(parser, '--filter-seed', C, 'filter_seed')
    option(parser, '--drive-seed', C, 'drive_seed')
    option(parser, '--measurement-sigma', C, 'measurement_sigma')
    option(parser, '--data-dir', C, 'data_dir')


def resolve_config(ns: argparse.Namespace):
    """`DemoConfig`: the defaults with the flags given (``--config`` is a field: the node's)."""
    from rewag_ros.base.config import from_dict
    from rewag_ros.cli.options import given
    from rewag_ros.tools.demo import DemoConfig
    return from_dict(DemoConfig, given(ns))


def run(ns: argparse.Namespace) -> int:
    """Run the demo; 0 on success."""
    from rewag_ros.tools.demo import main
    main(resolve_config(ns), ns.out)
    return 0
