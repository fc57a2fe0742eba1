"""``rewag train``: two-stage training of the pose-aware Siamese network on VIGOR-layout data."""

from __future__ import annotations

import argparse

HELP = ('train the pose-aware Siamese network (triplet then trinomial) on VIGOR-layout data; '
        'works under torchrun --nproc_per_node=N (DDP)')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``rewag train`` (config flags only when given)."""
    from rewag_ros.cli.options import option
    parser.add_argument('--data', required=True, nargs='+',
                        help='VIGOR-layout data root(s); cities of all roots are used')
    parser.add_argument('--config', default=None, metavar='YAML',
                        help='YAML with TrainConfig fields (model: section inside; unknown keys '
                             'are refused); flags given on the command line override it')
    parser.add_argument('--out', required=True, help='run directory')
    parser.add_argument('--resume', action='store_true', help='continue from RUN/checkpoint')
    # TrainConfig imports torch: the flags name their fields without importing it for --help
    option(parser, '--variant', None, 'model.variant', choices=['rewag', 'heading_only', 'wag'],
           help='model.variant')
    option(parser, '--backbone', None, 'model.backbone', help='model.backbone')
    option(parser, '--seed', None, 'seed', type=int, help='seed')
    parser.add_argument('--epochs', type=int, nargs=2, default=None, metavar=('TRIPLET', 'TRI'),
                        help='epochs_triplet and epochs_trinomial')
    option(parser, '--init-weights', None, 'init_weights', metavar='WEIGHTS',
           help='init_weights: fine-tune from this weights file (same model config)')
    parser.add_argument('--cache-dir', default=None,
                        help='share decoded images between concurrent runs via this folder '
                             '(memory only; same result)')
    parser.add_argument('--no-progress', action='store_true', help='hide progress bars')


def resolve_config(ns: argparse.Namespace):
    """`TrainConfig`: defaults < ``--config`` YAML < the flags given."""
    from rewag_ros.cli.options import resolve
    from rewag_ros.train.trainer import TrainConfig
    extra = {}
    if ns.epochs:
        extra = {'epochs_triplet': ns.epochs[0], 'epochs_trinomial': ns.epochs[1]}
    return resolve(TrainConfig, ns, extra)


def run(ns: argparse.Namespace) -> int:
    """Run ``rewag train``."""
    from rewag_ros.train.trainer import main
    cfg = resolve_config(ns)
    path = main(cfg, ns.data, ns.out, resume=ns.resume, progress=not ns.no_progress,
                cache_dir=ns.cache_dir)
    import os
    if os.environ.get('RANK', '0') == '0':
        print(f'weights: {path}')
    return 0
