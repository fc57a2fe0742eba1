"""``rewag eval-pairs``: retrieval metrics of a weights file on a VIGOR-layout split."""

from __future__ import annotations

import argparse

HELP = 'retrieval metrics (R@1, R@5, R@1%, hit rate, pose accuracy) + similarity histogram'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``rewag eval-pairs``."""
    parser.add_argument('--weights', required=True, help='model .safetensors')
    parser.add_argument('--data', required=True, nargs='+', help='VIGOR-layout data root(s)')
    parser.add_argument('--out', required=True, help='output directory')
    parser.add_argument('--variant', default=None, choices=['rewag', 'heading_only', 'wag'],
                        help='evaluate with this pose mask (default: the trained variant)')
    parser.add_argument('--split', default='same_area_balanced_test.txt',
                        help='split file name under splits/<City>/')
    parser.add_argument('--seed', type=int, default=0, help='seed of the query headings')
    parser.add_argument('--max-queries', type=int, default=0, help='0 = all panoramas')
    parser.add_argument('--headings', default=None, type=_headings,
                        help='comma-separated compass bearings (deg): one 90 deg crop of every '
                             'panorama at each (default: one seeded random bearing)')


def _headings(text: str) -> tuple[float, ...]:
    try:
        out = tuple(float(h) for h in text.split(',') if h.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected e.g. 0,90,180,270, got {text!r}')
    if not out:
        raise argparse.ArgumentTypeError('give at least one bearing')
    return out


def run(ns: argparse.Namespace) -> int:
    """Run ``rewag eval-pairs``."""
    import json

    from rewag_ros.train.evaluation import main
    path = main(ns.weights, ns.data, ns.out, variant=ns.variant, split=ns.split, seed=ns.seed,
                max_queries=ns.max_queries, headings=ns.headings)
    m = json.loads(path.read_text())
    print(f'{m["eval_variant"]}: R@1 {m["r@1"]:.3f}  R@5 {m["r@5"]:.3f}  R@1% {m["r@1%"]:.3f}  '
          f'hit {m["hit_rate"]:.3f}  pose_acc {m["pose_acc"]:.3f}  median rank '
          f'{m["median_rank"]:g}  ({m["queries"]} queries, {m["gallery"]} tiles) -> {path}')
    return 0
