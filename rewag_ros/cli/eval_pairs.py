"""``rewag eval-pairs``: retrieval metrics of a matcher on a VIGOR-layout split."""

from __future__ import annotations

import argparse

HELP = 'retrieval metrics (R@1, R@5, R@1%, hit rate, pose accuracy) + similarity histogram'
MATCHERS = ('auto', 'network', 'view-warp', 'warp-field', 'warp-field-teacher',
            'warp-field-table')
# the cascade's depth on the table's ranking when --rerank is not given (doc/model.md: the
# depth at which it ranks as the teacher alone does on the development pairs)
DEFAULT_RERANK = 15
# flags that set a FieldTableConfig field (the table of --matcher warp-field-table)
TABLE_FLAGS = {'--table-rows': 'rows', '--basis-dims': 'basis_dims',
               '--aerial-precision': 'aerial_precision'}


def _out_of_range(table: dict) -> list[str]:
    """Messages for the given table flags outside their `FieldTableConfig` field's range."""
    from rewag_ros.base.config import field_range, in_range, range_text
    from rewag_ros.cli.options import field_of
    from rewag_ros.model.field_table import FieldTableConfig
    out = []
    for flag, name in TABLE_FLAGS.items():
        rng = field_range(field_of(FieldTableConfig, name)[0])   # None for the choice fields
        value = table.get(name)
        if value is not None and rng is not None and not in_range(value, rng):
            out.append(f'{flag} must be in {range_text(rng)}, got {value:g}')
    return out


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``rewag eval-pairs``."""
    parser.add_argument('--matcher', default='auto', choices=MATCHERS,
                        help="'auto' (default): 'warp-field-table' with the shipped warp "
                             'field (models/warp_field_default.safetensors) without --weights, '
                             "else 'warp-field-table' for a warp field's weights and 'network' "
                             "for a network's; 'network': a trained weights file (--weights); "
                             "'view-warp': "
                             'zero-shot, no weights: the aerial warped into the camera view '
                             "(flat ground) and compared with ImageNet features; 'warp-field': "
                             'a trained warp field (--weights from `rewag warp-field train`), '
                             'the view-warp matcher distilled into an aerial branch; '
                             "'warp-field-teacher': that field's teacher in the field's space "
                             '(the view-warp matcher, projected as the field is): the score '
                             "of a field that matched its teacher exactly; 'warp-field-table': "
                             'the same field scored as the filter can afford it (tabulated per '
                             'cell, --table-rows points per view column)')
    parser.add_argument('--weights', default=None,
                        help='model .safetensors (required with --matcher network and '
                             'the warp-field matchers)')
    parser.add_argument('--data', required=True, nargs='+', help='VIGOR-layout data root(s)')
    parser.add_argument('--out', required=True, help='output directory')
    parser.add_argument('--variant', default=None, choices=['rewag', 'heading_only', 'wag'],
                        help='network: evaluate with this pose mask (default: the trained '
                             "variant); warp-field-table: 'heading_only' reads each aerial from "
                             "its centre at the query's heading, 'wag' averages 8 headings there "
                             "(default: what the field was trained for, 'rewag' (the query's "
                             "pose) for the shipped one)")
    parser.add_argument('--camera-height-m', type=float, default=None,
                        help='view-warp only: camera height above the ground in metres '
                             '(default: ViewWarpConfig.camera_height_m; metrics.json records '
                             'the one used)')
    parser.add_argument('--backbone', default=None,
                        help='view-warp only: the ImageNet-pretrained backbone it compares '
                             'with (default: ViewWarpConfig.backbone, efficientnet_lite0; '
                             "'vgg16': the paper's, from HED)")
    from rewag_ros.cli.options import field_of, option
    from rewag_ros.model.field_table import FieldTableConfig
    for flag, name in TABLE_FLAGS.items():       # the field's type, choices, help and default
        text = field_of(FieldTableConfig, name)[0].metadata['description']
        option(parser, flag, FieldTableConfig, name, help=f'warp-field-table only: {text}')
    parser.add_argument('--rerank', type=int, default=None,
                        help="warp-field-table only: re-order each query's K best aerials by "
                             "the field's teacher (the view-warp matcher) on the aerial as a "
                             "field map stores it: the filter's mode check as a cascade "
                             f'(default {DEFAULT_RERANK}; 0: the table alone; a --variant '
                             'masks the teacher as it masks the table)')
    parser.add_argument('--tile-offset-m', type=float, default=None,
                        help="warp-field-table only: move each query's tile centre, which "
                             "--variant heading_only / wag read from, so that the camera lies "
                             'uniformly within R metres of it on each axis, as a particle lies '
                             'anywhere in its tile (seeded by --seed; 30: a 60 m tile; default '
                             "0: the tile centre is the aerial's centre, the camera's place in "
                             'imported real pairs)')
    parser.add_argument('--split', default='same_area_balanced_test.txt',
                        help='split file name under splits/<City>/')
    parser.add_argument('--seed', type=int, default=0, help='seed of the query headings')
    parser.add_argument('--max-queries', type=int, default=0, help='0 = all panoramas')
    parser.add_argument('--headings', default=None, type=_headings,
                        help='comma-separated compass bearings (deg): one 90 deg crop of every '
                             'panorama at each (default: one seeded random bearing)')
    parser.set_defaults(_eval_pairs_parser=parser)


def _headings(text: str) -> tuple[float, ...]:
    try:
        out = tuple(float(h) for h in text.split(',') if h.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected e.g. 0,90,180,270, got {text!r}')
    if not out:
        raise argparse.ArgumentTypeError('give at least one bearing')
    return out


def resolve_matcher(ns: argparse.Namespace) -> None:
    """Resolve ``--matcher auto`` in ``ns`` (and its shipped weights) to a concrete matcher."""
    if getattr(ns, 'matcher', 'auto') != 'auto':
        return
    if not ns.weights:
        from rewag_ros.base.paths import default_paths
        ns.matcher, ns.weights = 'warp-field-table', str(default_paths()['field'])
        return
    from rewag_ros.model.field_ground import is_field_file
    ns.matcher = 'warp-field-table' if is_field_file(ns.weights) else 'network'


def _check(ns: argparse.Namespace) -> None:
    """Refuse options that do not apply to the chosen matcher (argparse error, exit 2)."""
    resolve_matcher(ns)
    problem = None
    from rewag_ros.cli.options import given
    table = given(ns)
    bad_range = _out_of_range(table)
    rerank = getattr(ns, 'rerank', None)
    offset = getattr(ns, 'tile_offset_m', None)
    table_only = [flag for flag, name in TABLE_FLAGS.items() if name in table]
    table_only += [flag for flag, v in (('--rerank', rerank), ('--tile-offset-m', offset))
                   if v is not None]
    if table_only and ns.matcher != 'warp-field-table':
        problem = f'{table_only[0]} applies to --matcher warp-field-table only'
    elif rerank is not None and rerank < 0:
        problem = f'--rerank must be >= 0, got {rerank}'
    elif offset is not None and not 0.0 <= offset <= 60.0:
        problem = f'--tile-offset-m must be in [0, 60], got {offset:g}'
    elif bad_range:
        problem = bad_range[0]
    elif getattr(ns, 'backbone', None) is not None and ns.matcher != 'view-warp':
        problem = '--backbone applies to --matcher view-warp only'
    elif ns.matcher == 'network':
        if not ns.weights:
            problem = '--weights is required with --matcher network'
        elif ns.camera_height_m is not None:
            problem = '--camera-height-m applies to --matcher view-warp only'
    elif ns.matcher.startswith('warp-field'):
        table = ns.matcher == 'warp-field-table'
        if not ns.weights:
            problem = f'--weights is required with --matcher {ns.matcher}'
        elif (ns.variant and not table) or ns.camera_height_m is not None:
            problem = (f'--matcher {ns.matcher} keeps the geometry the field was trained '
                       f'with; drop --variant / --camera-height-m')
    elif ns.weights or ns.variant:
        problem = ('--matcher view-warp uses no trained network; drop --weights / --variant')
    if problem:
        parser = getattr(ns, '_eval_pairs_parser', None)
        if parser is None:
            raise SystemExit(f'rewag eval-pairs: error: {problem}')
        parser.error(problem)


def _rerank(ns: argparse.Namespace) -> int:
    return DEFAULT_RERANK if ns.rerank is None else ns.rerank


def run(ns: argparse.Namespace) -> int:
    """Run ``rewag eval-pairs``."""
    import json

    _check(ns)
    if ns.matcher == 'view-warp':
        from rewag_ros.evaluation.view_warp_pairs import evaluate
        from rewag_ros.model.view_warp import ViewWarpConfig
        given = {k: v for k, v in (('camera_height_m', ns.camera_height_m),
                                   ('backbone', ns.backbone)) if v is not None}
        cfg = ViewWarpConfig(**given)
        path = evaluate(ns.data, ns.out, cfg, split=ns.split, seed=ns.seed,
                        max_queries=ns.max_queries, headings=ns.headings)
        label = f'view-warp (h={cfg.camera_height_m:g} m, {cfg.backbone})'
    elif ns.matcher == 'warp-field':
        from rewag_ros.evaluation.warp_field_pairs import evaluate_field
        path = evaluate_field(ns.weights, ns.data, ns.out, split=ns.split, seed=ns.seed,
                              max_queries=ns.max_queries, headings=ns.headings)
        label = f'warp-field ({ns.weights})'
    elif ns.matcher == 'warp-field-teacher':
        from rewag_ros.evaluation.warp_field_pairs import evaluate_field_teacher
        path = evaluate_field_teacher(ns.weights, ns.data, ns.out, split=ns.split,
                                      seed=ns.seed, max_queries=ns.max_queries,
                                      headings=ns.headings)
        label = f'warp-field-teacher ({ns.weights})'
    elif ns.matcher == 'warp-field-table':
        from rewag_ros.cli.options import resolve
        from rewag_ros.evaluation.warp_field_pairs import evaluate_field_table
        from rewag_ros.model.field_table import FieldTableConfig
        table = resolve(FieldTableConfig, ns)
        path = evaluate_field_table(ns.weights, ns.data, ns.out, split=ns.split,
                                    seed=ns.seed, max_queries=ns.max_queries,
                                    headings=ns.headings, table=table,
                                    rerank=_rerank(ns), variant=ns.variant,
                                    tile_offset_m=ns.tile_offset_m or 0.0)
        # printed after the mask the field ran under (its own by default, in metrics.json)
        label = (f' ({ns.weights}, {table.rows} rows'
                 + (f', teacher re-ranks the best {_rerank(ns)})' if _rerank(ns) else ')'))
    else:
        from rewag_ros.train.evaluation import main
        path = main(ns.weights, ns.data, ns.out, variant=ns.variant, split=ns.split,
                    seed=ns.seed, max_queries=ns.max_queries, headings=ns.headings)
        label = None
    m = json.loads(path.read_text())
    if ns.matcher == 'warp-field-table':
        label = f'warp-field-table {m["eval_variant"]}{label}'
    print(f'{label or m["eval_variant"]}: R@1 {m["r@1"]:.3f}  R@5 {m["r@5"]:.3f}  '
          f'R@1% {m["r@1%"]:.3f}  hit {m["hit_rate"]:.3f}  pose_acc {m["pose_acc"]:.3f}  '
          f'(other tile {m["pose_acc_other_tile"]:.3f})  median rank {m["median_rank"]:g}  '
          f'({m["queries"]} queries, {m["gallery"]} tiles) -> {path}')
    return 0
