"""``rewag eval-tour``: drives through the filter over a mosaic of real cross-view pairs."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = ('drives through the filter on real photographs: the aerials of real pairs laid out as '
        'one map, a photo of each place at its stop, with a control on shuffled photos')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the options of ``rewag eval-tour``."""
    from rewag_ros.cli.options import add_config, option
    from rewag_ros.evaluation.pair_tour import PairTourConfig as C
    parser.add_argument('--data', required=True, type=Path,
                        help='VIGOR-layout root of real pairs, one aerial per pair with the '
                             'camera at its centre (`rewag pairs import`)')
    parser.add_argument('--out', required=True, type=Path,
                        help='output folder (the mosaic, its database, metrics.json, tour.png)')
    parser.add_argument('--weights', default=None, type=Path,
                        help='a warp field (default: the shipped one; its field map is built '
                             'over a database of the shipped network) or a network')
    for flag, name in (('--tours', 'tours'), ('--stops', 'stops'), ('--look', 'look'),
                       ('--headings', 'headings'), ('--camera-hfov-deg', 'camera_hfov_deg'),
                       ('--camera-pitch-deg', 'camera_pitch_deg'),
                       ('--imagery-mpp', 'imagery_mpp'), ('--places', 'places'),
                       ('--seed', 'seed')):
        option(parser, flag, C, name)
    parser.add_argument('--threads', type=int, default=1,
                        help='torch threads (default 1, as the node)')
    add_config(parser, C)


def run(ns: argparse.Namespace) -> int:
    """Build the mosaic's database (and field map), run the drives, print the summary."""
    import shutil

    import torch

    from rewag_ros.base.errors import DataError
    from rewag_ros.base.paths import default_paths
    from rewag_ros.cli.options import resolve
    from rewag_ros.evaluation.pair_tour import PairTourConfig, pair_mosaic
    from rewag_ros.model.field_ground import is_field_file
    torch.set_num_threads(max(1, ns.threads))
    cfg = resolve(PairTourConfig, ns)
    weights = ns.weights or default_paths()['field']
    if not Path(weights).is_file():
        raise DataError(f'weights file {weights} does not exist')
    if ns.out.exists():
        raise DataError(f'{ns.out} exists; pick a new output folder')
    mosaic = pair_mosaic(ns.data, cfg.seed, places=cfg.places)
    try:
        r = _tour(ns.out, cfg, mosaic, Path(weights), is_field_file(weights))
    except BaseException:
        shutil.rmtree(ns.out, ignore_errors=True)      # it did not exist: nothing half-made
        raise
    for key in ('real', 'control'):
        s = r[key]
        at = s['median_localized_stop']
        print(f'{key}: {s["localized"]} of {s["drives"]} drives localized (within '
              f'{cfg.localized_m:g} m from then on)'
              + ('' if at is None else f', median from stop {at + 1:g}')
              + f'; final error median {s["median_final_error_m"]:.0f} m; tracking at the '
              f'end {s["tracking_at_end"]} (right {s["right_at_end"]}), drives with a wrong '
              f'lock {s["wrong_lock_drives"]}')
    print(f'{r["places"]} places of {r["aerial_m"]:.0f} m, mosaic {r["mosaic_m"]:.0f} m '
          f'-> {ns.out / "metrics.json"}, {ns.out / "tour.png"}')
    return 0


def _tour(out: Path, cfg, mosaic, weights: Path, field: bool) -> dict:
    """Write the mosaic, build its database (and a field's map), run the drives."""
    from rewag_ros.base.paths import default_paths
    from rewag_ros.evaluation.pair_tour import evaluate_tour, write_mosaic_geotiff
    from rewag_ros.localization.calibration import find_calibration
    from rewag_ros.localization.localizer import Localizer
    from rewag_ros.maps import tile_db_builder
    from rewag_ros.maps.field_map import FieldMap, open_field
    from rewag_ros.maps.tile_db import TileDatabase
    from rewag_ros.model.view_warp import ViewWarpConfig
    from rewag_ros.model.warp_field import load_field
    from rewag_ros.model.weights import load_model
    (out / 'map').mkdir(parents=True)
    tif = write_mosaic_geotiff(mosaic, out / 'map' / 'mosaic.tif', cfg.imagery_mpp)
    db_dir = out / 'map' / 'db'
    # a field's map lies over a database of the shipped network, as `rewag db field` expects
    net = default_paths()['model'] if field else weights
    build = tile_db_builder.DbBuildConfig()
    with tile_db_builder.open_imagery([tif], build) as src:
        tile_db_builder.main(build, [net], [db_dir], src)
        if field:
            bounds = TileDatabase.open(db_dir).bounds
            FieldMap.build(load_field(weights), src, bounds, db_dir=db_dir, progress=True)
    if field:
        model, db, fmap = open_field(weights, db_dir)
    else:
        model, fmap = load_model(weights), None
        db = TileDatabase.open(db_dir, model=model)
    calibration = find_calibration(weights, model.identity)

    def localizer_for(loc_cfg):
        return Localizer(loc_cfg, model, db, calibration, field_map=fmap)

    return evaluate_tour(localizer_for, mosaic, out, cfg, ViewWarpConfig().crop_config(),
                         str(weights))
