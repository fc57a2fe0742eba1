"""``rewag train``: two-stage training of the pose-aware Siamese network on VIGOR-layout data."""

from __future__ import annotations

import argparse

HELP = ('train the pose-aware Siamese network (triplet then trinomial) on VIGOR-layout data; '
        'works under torchrun --nproc_per_node=N (DDP)')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``rewag train``."""
    parser.add_argument('--data', required=True, nargs='+',
                        help='VIGOR-layout data root(s); cities of all roots are used')
    parser.add_argument('--config', default=None, help='TrainConfig YAML (model: section inside)')
    parser.add_argument('--out', required=True, help='run directory')
    parser.add_argument('--resume', action='store_true', help='continue from RUN/checkpoint')
    parser.add_argument('--variant', default=None, choices=['rewag', 'heading_only', 'wag'],
                        help='override model.variant')
    parser.add_argument('--backbone', default=None, help='override model.backbone')
    parser.add_argument('--seed', type=int, default=None, help='override seed')
    parser.add_argument('--epochs', type=int, nargs=2, default=None, metavar=('TRIPLET', 'TRI'),
                        help='override epochs_triplet and epochs_trinomial')
    parser.add_argument('--init-weights', default=None,
                        help='fine-tune: start from this weights file (same model config)')
    parser.add_argument('--cache-dir', default=None,
                        help='share decoded images between concurrent runs via this folder '
                             '(memory only; same result)')
    parser.add_argument('--no-progress', action='store_true', help='hide progress bars')


def run(ns: argparse.Namespace) -> int:
    """Run ``rewag train``."""
    from rewag_ros.train.trainer import load_train_config, main
    over: dict = {}
    model: dict = {}
    if ns.variant:
        model['variant'] = ns.variant
    if ns.backbone:
        model['backbone'] = ns.backbone
    if model:
        over['model'] = model
    if ns.seed is not None:
        over['seed'] = ns.seed
    if ns.epochs:
        over['epochs_triplet'], over['epochs_trinomial'] = ns.epochs
    if ns.init_weights:
        over['init_weights'] = ns.init_weights
    cfg = load_train_config(ns.config, over)
    path = main(cfg, ns.data, ns.out, resume=ns.resume, progress=not ns.no_progress,
                cache_dir=ns.cache_dir)
    import os
    if os.environ.get('RANK', '0') == '0':
        print(f'weights: {path}')
    return 0
