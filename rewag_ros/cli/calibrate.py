"""``rewag calibrate``: fit the measurement model of a set of weights on held-out data."""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

HELP = ('fit the similarity likelihood (sigma, consecutive-frame tempering, lock-monitor '
        'statistics) of weights on held-out pairs and drives -> <weights stem>.calib.yaml')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Register the calibration options."""
    parser.add_argument('--weights', required=True, type=Path, help='weights (.safetensors)')
    parser.add_argument('--data', nargs='*', default=[], type=Path, metavar='PAIRS',
                        help='VIGOR-layout pairs (`rewag sim pairs`) of worlds NOT used for '
                             'training; every pair of each city is used (network weights; a '
                             'warp field is calibrated on --bag drives alone)')
    parser.add_argument('--bag', nargs='*', default=[], type=Path,
                        help='drive bag(s) of a held-out world for the consecutive-frame '
                             'correlation (none: each update counts as one independent look)')
    parser.add_argument('--db', type=Path, default=None,
                        help='tile DB of the --bag world built with these weights (for a warp '
                             'field: with its field map, `rewag db field`)')
    parser.add_argument('--near-offset-m', type=float, nargs=2, default=[15.0, 45.0],
                        metavar=('MIN', 'MAX'),
                        help='warp field: distance of the near wrong poses from the truth')
    parser.add_argument('--hypotheses', type=int, default=16,
                        help='wrong hypotheses per drive (fixed offsets from the truth)')
    parser.add_argument('--offset-m', type=float, nargs=2, default=[150.0, 900.0],
                        metavar=('MIN', 'MAX'), help='range of their distance from the truth')
    parser.add_argument('--max-queries', type=int, default=0, help='pairs used (0: all)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--threads', type=int, default=1, help='torch threads (0: default)')
    parser.add_argument('--out', type=Path, default=None,
                        help='calibration YAML (default: <weights stem>.calib.yaml next to '
                             'the weights, where the node and rewag eval look for it)')


def run(ns: argparse.Namespace) -> int:
    """Collect the samples, fit, write the YAML and a plot beside it."""
    import numpy as np

    from rewag_ros.base.errors import ConfigError
    from rewag_ros.localization import calibration as C
    from rewag_ros.localization import calibration_samples as S
    from rewag_ros.model import load_model
    if ns.threads:
        import torch
        torch.set_num_threads(ns.threads)
    if ns.bag and ns.db is None:
        raise ConfigError('--bag needs --db: the tile DB of that world built with --weights '
                          '(`rewag db build --world WORLD --weights W --out DB`)')
    from rewag_ros.model.field_ground import is_field_file
    if is_field_file(ns.weights):
        return _field(ns)
    if not ns.data:
        raise ConfigError('--data: give VIGOR-layout pairs of a held-out world '
                          '(`rewag sim pairs`)')
    model = load_model(ns.weights)
    pairs = [S.pair_samples(model, root, seed=ns.seed, max_queries=ns.max_queries)
             for root in ns.data]
    sims = {k: np.concatenate([p[k] for p in pairs]) for k in ('true', 'near', 'far')}
    sigma = C.fit_sigma(sims['true'])
    sequences, drive_true, drive_far = [], [], []
    if ns.bag:
        from rewag_ros.localization.localizer import Localizer, LocalizerConfig
        from rewag_ros.maps.tile_db import TileDatabase
        db = TileDatabase.open(ns.db, model=model)
        loc = Localizer(LocalizerConfig(particles=1, measurement_sigma=sigma), model, db)
        offsets = S.wrong_offsets(ns.hypotheses, *ns.offset_m, seed=ns.seed)
        for bag in ns.bag:
            s_true, s_wrong = S.drive_samples(loc, bag, offsets, loc.cfg.update_min_d)
            sequences += _sequences(s_true, s_wrong, sigma)
            drive_true.append(s_true)
            drive_far.append(s_wrong.ravel())
    command = 'rewag calibrate ' + shlex.join(_argv(ns))
    cal = C.fit(sims['true'], sims['near'], sims['far'], sequences,
                model_identity=model.identity, command=command)
    if drive_true:
        dt, df = np.concatenate(drive_true), np.concatenate(drive_far)
        cal.samples.update({'drive_true_mean': float(np.nanmean(dt)),
                            'drive_far_mean': float(np.nanmean(df)),
                            'drive_sigma': C.fit_sigma(dt)})
    return _write(cal, sims, sequences, ns)


def _write(cal, sims: dict, sequences: list, ns: argparse.Namespace) -> int:
    """Save the calibration and its plot; print the summary."""
    from rewag_ros.localization import calibration as C
    out = ns.out or C.calibration_path(ns.weights)
    cal.save(out)
    from rewag_ros.evaluation.plots import plot_calibration
    png = plot_calibration(cal, sims, sequences, Path(out).with_suffix('.png'))
    print(f'sigma {cal.sigma:.3f}, looks per update {cal.looks_per_update:.3f} '
          f'(tau {cal.samples["autocorrelation_time_updates"]:.2f}), effective sigma '
          f'{cal.effective_sigma:.3f}; true {cal.true_mean:.3f}+-{cal.true_std:.3f}, near '
          f'{cal.near_mean:.3f}+-{cal.near_std:.3f}, far {cal.far_mean:.3f}+-{cal.far_std:.3f}')
    print(f'wrote {out} and {png}')
    return 0


def _field(ns: argparse.Namespace) -> int:
    """
    Calibrate a warp field on drives alone: true, near and far wrong poses along each drive.

    The field has no tiles, so the pairs' classes become offsets from the truth that moves
    with the robot: near (``--near-offset-m``) and far (``--offset-m``, also the sequences).
    """
    import numpy as np

    from rewag_ros.base.errors import ConfigError
    from rewag_ros.localization import calibration as C
    from rewag_ros.localization import calibration_samples as S
    from rewag_ros.localization.localizer import Localizer, LocalizerConfig
    from rewag_ros.maps.field_map import open_field
    if not ns.bag:
        raise ConfigError('a warp field is calibrated on drives: give --bag (drives of a world '
                          'not used for training) and --db (its tile DB with a field map)')
    if ns.data:
        raise ConfigError('--data (pairs) is for network weights; a warp field is calibrated '
                          'on --bag drives alone')
    ground, db, fmap = open_field(ns.weights, ns.db)
    loc = Localizer(LocalizerConfig(particles=1, measurement_sigma=1.0), ground, db,
                    field_map=fmap)
    far = S.wrong_offsets(ns.hypotheses, *ns.offset_m, seed=ns.seed)
    near = S.wrong_offsets(ns.hypotheses, *ns.near_offset_m, seed=ns.seed + 1)
    true, s_near, s_far = [], [], []
    for bag in ns.bag:
        s_true, s_wrong = S.drive_samples(loc, bag, np.vstack([near, far]),
                                          loc.cfg.update_min_d)
        true.append(s_true)
        s_near.append(s_wrong[:, :len(near)])
        s_far.append(s_wrong[:, len(near):])
    sigma = C.fit_sigma(np.concatenate(true))
    sequences = []
    for s_true, s_wrong in zip(true, s_far):
        sequences += _sequences(s_true, s_wrong, sigma)
    sims = {'true': np.concatenate(true), 'near': np.concatenate(s_near).ravel(),
            'far': np.concatenate(s_far).ravel()}
    cal = C.fit(sims['true'], sims['near'], sims['far'], sequences,
                model_identity=ground.identity,
                command='rewag calibrate ' + shlex.join(_argv(ns)))
    return _write(cal, sims, sequences, ns)


def _sequences(s_true, s_wrong, sigma: float) -> list:
    """Per hypothesis, the finite log-likelihood differences truth minus it along a drive."""
    import numpy as np
    ll = -np.square(1.0 - np.column_stack([s_true, s_wrong])) / (2 * sigma ** 2)
    d = ll[:, :1] - ll[:, 1:]                                 # (K, J) truth minus hypothesis
    return [d[np.isfinite(d[:, j]), j] for j in range(d.shape[1])]


def _argv(ns: argparse.Namespace) -> list[str]:
    args = ['--weights', str(ns.weights)]
    if ns.data:
        args += ['--data', *map(str, ns.data)]
    if ns.bag:
        args += ['--bag', *map(str, ns.bag), '--db', str(ns.db)]
    if not ns.data:
        args += ['--near-offset-m', *map(str, ns.near_offset_m)]
    return args + ['--hypotheses', str(ns.hypotheses), '--offset-m', *map(str, ns.offset_m),
                   '--max-queries', str(ns.max_queries), '--seed', str(ns.seed)]
