"""``rewag eval``: replay drive bags offline through the localizer and score them."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = 'replay drive bags through the particle filter (no ROS): metrics.json, plots, tables'
VARIANT_CHOICES = ('rewag', 'heading_only', 'wag', 'all', 'auto')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the evaluation options."""
    parser.add_argument('--db', nargs='+', required=True, metavar='[VARIANT=]DB',
                        help='tile database(s); one per variant as VARIANT=DB for --variant all')
    parser.add_argument('--weights', nargs='+', required=True, metavar='[VARIANT=]W',
                        help='weights; one per variant as VARIANT=W for --variant all (a single '
                             'file is then run with each variant\'s pose mask applied)')
    parser.add_argument('--bag', nargs='+', required=True, type=Path, help='drive bag(s)')
    parser.add_argument('--variant', default='auto', choices=VARIANT_CHOICES)
    parser.add_argument('--particles', type=int, default=30000)
    parser.add_argument('--init-offset-m', type=float, nargs='+', default=[1300.0],
                        help='initial mean offset from the true start, per bag (< 0: uniform)')
    parser.add_argument('--init-std-m', type=float, nargs='+', default=[900.0],
                        help='initial isotropic std, per bag')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--measurement-sigma', type=float, default=None)
    parser.add_argument('--heading-source', choices=('compass', 'imu'), default='compass')
    parser.add_argument('--max-updates', type=int, default=0)
    parser.add_argument('--world', type=Path, default=None,
                        help='world dir: build a missing --db from it with the given weights')
    parser.add_argument('--config', type=Path, help='YAML with EvalConfig overrides')
    parser.add_argument('--no-plots', action='store_true')
    parser.add_argument('--diagnose', type=int, nargs='*', default=[], metavar='K',
                        help='write similarity/likelihood maps around the truth at updates K')
    parser.add_argument('--ideal-posterior', action='store_true',
                        help='also compute the exact posterior over shifted copies of the true '
                             'path (ideal.* in --config; about 2.5 s per update on a city)')
    parser.add_argument('--threads', type=int, default=1,
                        help='torch threads (default 1: on a shared 2-core CPU, 2 OpenMP threads '
                             'are up to 50x slower under contention; 0: torch default)')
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


def run(ns: argparse.Namespace) -> int:
    """Load models and DBs per variant, evaluate every bag, print the table."""
    from rewag_ros.base.config import load_config, replace
    from rewag_ros.evaluation.bag_eval import EvalConfig, evaluate_all
    from rewag_ros.maps import tile_db
    from rewag_ros.model import load_model
    if ns.threads:
        import torch
        torch.set_num_threads(ns.threads)
    cfg = load_config(EvalConfig, ns.config)
    loc_changes = {'particles': ns.particles, 'seed': ns.seed}
    if ns.measurement_sigma is not None:
        loc_changes['measurement_sigma'] = ns.measurement_sigma
    cfg = replace(cfg, localizer=replace(cfg.localizer, **loc_changes),
                  heading_source=ns.heading_source, max_updates=ns.max_updates,
                  plots=not ns.no_plots, diagnose_updates=list(ns.diagnose),
                  ideal_posterior=cfg.ideal_posterior or ns.ideal_posterior)
    if ns.variant == 'all':
        variants = ['rewag', 'heading_only', 'wag']
    elif ns.variant == 'auto':
        variants = ['auto']
    else:
        variants = [ns.variant]
    weights = _per_variant(ns.weights, variants, 'weights')
    dbs = _per_variant(ns.db, variants, 'db')
    runs = []
    for v in variants:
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
            build_db(DbBuildConfig(tile_size_m=stored.cfg.tile_size_m), weights[v],
                     db_path, WorldSource(ns.world), model=stored)
        db = tile_db.TileDatabase.open(db_path, model=model, model_identity=identity)
        runs.append((model.cfg.variant, model, db, weights[v]))
    offsets = _broadcast(ns.init_offset_m, len(ns.bag), '--init-offset-m')
    stds = _broadcast(ns.init_std_m, len(ns.bag), '--init-std-m')
    results = evaluate_all(cfg, runs, list(ns.bag), ns.out, list(zip(offsets, stds)))
    from rewag_ros.evaluation.bag_eval import table_markdown
    print(table_markdown(results))
    print(f'wrote {ns.out}')
    return 0
