"""``rewag eval``: replay drive bags offline through the localizer and score them."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = 'replay drive bags through the particle filter (no ROS): metrics.json, plots, tables'
VARIANT_CHOICES = ('rewag', 'heading_only', 'wag', 'all', 'auto')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the evaluation options (config flags: `EvalConfig` fields, only when given)."""
    from rewag_ros.cli.options import add_config, option
    from rewag_ros.evaluation.bag_eval import EvalConfig as C
    parser.add_argument('--db', nargs='+', required=True, metavar='[VARIANT=]DB',
                        help='tile database(s); one per variant as VARIANT=DB for --variant all')
    parser.add_argument('--weights', nargs='+', default=None, metavar='[VARIANT=]W',
                        help='weights; one per variant as VARIANT=W for --variant all (a single '
                             'file is then run with each variant\'s pose mask applied); '
                             'default, as the node: the shipped warp field if the database '
                             'holds a field map, else the shipped network')
    parser.add_argument('--bag', nargs='+', required=True, type=Path, help='drive bag(s)')
    parser.add_argument('--variant', default='auto', choices=VARIANT_CHOICES)
    add_config(parser, C)
    option(parser, '--particles', C, 'localizer.particles')
    option(parser, '--seed', C, 'localizer.seed')
    option(parser, '--measurement-sigma', C, 'localizer.measurement_sigma')
    option(parser, '--init', C, 'init')
    parser.add_argument('--init-offset-m', type=float, nargs='+', default=argparse.SUPPRESS,
                        help='init_offset_m: one value, or one per bag (default: '
                             f'{C().init_offset_m})')
    parser.add_argument('--init-std-m', type=float, nargs='+', default=argparse.SUPPRESS,
                        help=f'init_std_m: one value, or one per bag (default: {C().init_std_m})')
    option(parser, '--heading-source', C, 'heading_source')
    topics = parser.add_argument_group(
        'bag topics', 'input topics (default: the raw-style names if the bag has them, else '
        'the robot-style ones, e.g. /front_camera/image_raw/compressed, /wheel/odometry, '
        '/imu/mag, /gps/fix)')
    option(topics, '--gt-topic', C, 'gt_topic',
           help='ground truth: a PoseStamped topic, or a NavSatFix topic (GPS, placed by the '
                'tile DB\'s geodetic origin), e.g. /gps/fix')
    for role, what in (('image', 'Image or CompressedImage'), ('camera-info', 'CameraInfo'),
                       ('odom', 'Odometry')):
        option(topics, f'--{role}-topic', C, f'topics.{role.replace("-", "_")}',
               help=f'{what} topic')
    topics.add_argument('--heading-topic', default=None,
                        help='topic of the --heading-source (Float64 bearing, Imu, MagneticField)')
    option(topics, '--declination-rad', C, 'declination_rad',
           help='magnetic declination (east > 0) for compass/magnetometer headings')
    option(topics, '--camera-yaw-rad', C, 'camera_yaw_rad',
           help='camera yaw in base_link (default: from /tf_static, else 0)')
    option(parser, '--max-updates', C, 'max_updates')
    parser.add_argument('--world', type=Path, default=None,
                        help='world dir: build a missing --db from it with the given weights')
    option(parser, '--no-plots', C, 'plots', action='store_false', help='write no plots')
    option(parser, '--diagnose', C, 'diagnose_updates', metavar='K')
    option(parser, '--ideal-posterior', C, 'ideal_posterior', action='store_true',
           help='also compute the exact posterior over shifted copies of the true path (ideal.* '
                'in --config; about 2.5 s per update on a city)')
    parser.add_argument('--threads', type=int, default=1,
                        help='torch threads (default 1: with other work on a small CPU, several '
                             'OpenMP threads can be up to 50x slower; 0: torch default)')
    parser.add_argument('--out', type=Path, required=True, help='report directory')


def _per_variant(items: list[str], variants: list[str], what: str) -> dict[str, str]:
    from rewag_ros.base.errors import ConfigError
    named = dict(i.split('=', 1) for i in items if '=' in i and i.split('=', 1)[0] in
                 VARIANT_CHOICES)
    plain = [i for i in items if not ('=' in i and i.split('=', 1)[0] in VARIANT_CHOICES)]
    if len(plain) > 1:
        raise ConfigError(f'give one {what} or VARIANT={what.upper()} items, got {plain}')
    out = {}
    for v in variants:
        if v in named:
            out[v] = named[v]
        elif plain:
            out[v] = plain[0]
        else:
            raise ConfigError(f'no {what} for variant {v!r} (give {v}={what.upper()})')
    return out


def _broadcast(values: list[float], n: int, what: str) -> list[float]:
    from rewag_ros.base.errors import ConfigError
    if len(values) == 1:
        return values * n
    if len(values) != n:
        raise ConfigError(f'{what}: give 1 value or one per bag ({n}), got {len(values)}')
    return values


def resolve_config(ns: argparse.Namespace, n_bags: int):
    """
    Return ``(EvalConfig, per-bag starts or None)``: defaults < ``--config`` < flags given.

    One ``--init-offset-m`` / ``--init-std-m`` value is the config's; several (one per bag) are
    returned as per-bag ``(offset, std)`` pairs for `evaluate_all`.
    """
    from rewag_ros.base.config import replace
    from rewag_ros.cli.options import resolve
    from rewag_ros.evaluation.bag_eval import EvalConfig
    per_bag = {k: getattr(ns, k) for k in ('init_offset_m', 'init_std_m') if hasattr(ns, k)}
    for flag, values in per_bag.items():
        _broadcast(values, n_bags, '--' + flag.replace('_', '-'))
    cfg = resolve(EvalConfig, ns, {k: v[0] for k, v in per_bag.items() if len(set(v)) == 1})
    if ns.heading_topic is not None:
        cfg = replace(cfg, topics=replace(cfg.topics, **{cfg.heading_source: ns.heading_topic}))
    if all(len(set(v)) == 1 for v in per_bag.values()):
        return cfg, None
    offsets = _broadcast(per_bag.get('init_offset_m', [cfg.init_offset_m]), n_bags,
                         '--init-offset-m')
    stds = _broadcast(per_bag.get('init_std_m', [cfg.init_std_m]), n_bags, '--init-std-m')
    return cfg, list(zip(offsets, stds))


def run(ns: argparse.Namespace) -> int:
    """Load models and DBs per variant, evaluate every bag, print the table."""
    from rewag_ros.base.errors import ConfigError
    from rewag_ros.evaluation.bag_eval import evaluate_all
    from rewag_ros.maps import tile_db
    from rewag_ros.model import load_model
    from rewag_ros.model.field_ground import is_field_file
    if ns.threads:
        import torch
        torch.set_num_threads(ns.threads)
    cfg, inits = resolve_config(ns, len(ns.bag))
    if ns.variant == 'all':
        variants = ['rewag', 'heading_only', 'wag']
    elif ns.variant == 'auto':
        variants = ['auto']
    else:
        variants = [ns.variant]
    dbs = _per_variant(ns.db, variants, 'db')
    if ns.weights is None:
        if variants != ['auto']:
            raise ConfigError(f'--variant {ns.variant} runs a weights file per variant: give '
                              f'--weights (VARIANT=W for --variant all)')
        from rewag_ros.base.paths import default_weights
        ns.weights = [str(default_weights(dbs['auto']))]
    weights = _per_variant(ns.weights, variants, 'weights')
    runs = []
    for v in variants:
        if is_field_file(weights[v]):
            if v != 'auto':
                raise ConfigError(f'{weights[v]} is a warp field, which has no {v!r} variant; '
                                  'run it with --variant auto')
            from rewag_ros.maps.field_map import open_field
            ground, db, fmap = open_field(weights[v], dbs[v])
            runs.append(('field', ground, db, weights[v], fmap))
            continue
        stored = load_model(weights[v])
        model = stored if v in ('auto', stored.cfg.variant) else load_model(weights[v], v)
        if model is not stored:
            print(f'note: {weights[v]} was trained as {stored.cfg.variant!r}; running it as '
                  f'{v!r} by masking the pose input (not a separately trained ablation)')
        identity = stored.identity
        db_path = Path(dbs[v])
        if not (db_path / tile_db.META_NAME).is_file() and ns.world is not None:
            print(f'building tile DB {db_path} from {ns.world} ...')
            from rewag_ros.maps.tile_db_builder import DbBuildConfig
            from rewag_ros.maps.tile_db_builder import main as build_db
            from rewag_ros.sim.map_sources import WorldSource
            build_db(DbBuildConfig(), weights[v],
                     db_path, WorldSource(ns.world), model=stored)
        db = tile_db.TileDatabase.open(db_path, model=model, model_identity=identity)
        runs.append((model.cfg.variant, model, db, weights[v]))
    results = evaluate_all(cfg, runs, list(ns.bag), ns.out, inits)
    from rewag_ros.evaluation.bag_eval import table_markdown
    print(table_markdown(results))
    print(f'wrote {ns.out}')
    return 0
