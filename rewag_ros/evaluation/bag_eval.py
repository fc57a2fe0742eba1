"""
Offline evaluation (``rewag eval``): replay a drive bag through the `Localizer`, score, plot.

The replay is what the ROS node does, without ROS: messages are fed in time order (odometry and
heading with stamps up to a frame's stamp go in before that frame); a frame triggers
`Localizer.update` when `Localizer.should_update` says the robot moved enough (the first frame
always updates). Ground truth is interpolated at each updated frame's stamp.

Inputs (`rewag_ros.evaluation.bag_inputs`): the topics of the raw-style or the robot-style bag
are found automatically, or named with ``topics`` (``--image-topic``, ...); compressed images
are decoded and a distorted or yawed camera is resampled to the network's crop; the ground
truth is a ``PoseStamped`` topic (``/ground_truth/pose``) or, with ``gt_topic`` naming a
``NavSatFix`` topic (``--gt-topic /gps/fix``), GPS fixes placed in the map frame by the tile
DB's geodetic origin. metrics.json names the source under ``inputs.ground_truth``.

Initialisation (``init``, at the first update): ``offset`` (the paper's protocol, default) draws
the particles from a Gaussian with isotropic ``init_std_m`` around a mean ``init_offset_m`` away
from the true start in a direction drawn from the seed; ``uniform`` spreads them over the whole
database; ``pose`` puts them all on the true start (tracking only).

Outputs in the report directory: ``metrics.json`` (`RunMetrics` fields + timings + provenance),
``eval_config.yaml``, ``trajectory.png`` (truth vs estimate with 2-sigma ellipses over the
satellite overview, full map + zoom), ``error.png``, ``spread.png``, ``particles.png`` (final
particle cloud). `evaluate_all` runs several variants x bags and writes ``table.md``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from rewag_ros.base.config import check_ranges, dump_config, param, replace
from rewag_ros.base.errors import BagError, ConfigError
from rewag_ros.evaluation.ideal_posterior import IdealPosterior, IdealPosteriorConfig
from rewag_ros.evaluation.metrics import run_metrics, summarize_timings
from rewag_ros.io.bag_reader import BagTopics
from rewag_ros.localization.calibration import find_calibration
from rewag_ros.localization.localizer import Localizer, LocalizerConfig


@dataclass(frozen=True)
class EvalConfig:
    """One offline run: localizer settings + the initialisation protocol."""

    localizer: LocalizerConfig = field(default_factory=LocalizerConfig,
                                       metadata={'description': 'the filter'})
    init: Literal['uniform', 'offset', 'pose'] = param(
        'offset', "start: 'uniform' over the whole DB, 'offset' (a Gaussian of init_std_m around "
        "a mean init_offset_m from the true start, in a seeded direction) or 'pose' (every "
        'particle on the true start: tracking only)')
    init_offset_m: float = param(1300.0, "distance of the 'offset' start's mean from the true "
                                 'start (m)', (0.0, 1e6))
    init_std_m: float = param(900.0, "isotropic std of the 'offset' start (m)", (0.0, 1e6))
    heading_source: Literal['compass', 'imu', 'magnetometer'] = param(
        'compass', 'heading input of the filter')
    declination_rad: float = param(
        0.0, 'magnetic -> true north (east of true north > 0, rad)', (-math.pi, math.pi))
    max_updates: int = param(0, 'stop after this many filter updates (0: all)', (0, None))
    plots: bool = param(True, 'write the plots')
    diagnose_updates: tuple[int, ...] = param(
        (), 'updates (1-based) to write similarity/likelihood maps around the truth at')
    diagnose_radius_m: float = param(600.0, 'radius of the diagnostic maps (m)', (0.0, None))
    diagnose_spacing_m: float = param(10.0, 'grid spacing of the diagnostic maps (m)',
                                      (0.1, None))
    ideal_posterior: bool = param(
        False, "also compute the exact posterior over shifted copies of the true path (ideal.*; "
        "slow; needs the 'offset' start)")
    ideal: IdealPosteriorConfig = field(default_factory=IdealPosteriorConfig,
                                        metadata={'description': 'the ideal posterior'})
    topics: BagTopics = field(default_factory=BagTopics, metadata={
        'description': "input topics by role ('': the raw-style name, else the robot-style one)"})
    gt_topic: str = field(default='', metadata={
        'description': "ground truth: a PoseStamped or a NavSatFix topic ('': "
                       "/ground_truth/pose, else the bag's NavSatFix topic)"})
    camera_yaw_rad: float | None = field(default=None, metadata={
        'description': 'camera yaw in base_link (rad; none: from /tf_static, else 0)'})

    def __post_init__(self):
        if self.heading_source not in ('compass', 'imu', 'magnetometer'):
            raise ConfigError(f'heading_source must be compass, imu or magnetometer, got '
                              f'{self.heading_source!r}')
        if self.init_offset_m < 0:
            raise ConfigError(f'init_offset_m must be >= 0, got {self.init_offset_m}; a start '
                              'uniform over the map is init: uniform (rewag eval --init uniform)')
        check_ranges(self)
        if self.ideal_posterior and self.init != 'offset':
            raise ConfigError(f"ideal_posterior needs the 'offset' start (init: offset), not "
                              f'{self.init!r}')


def init_mean(truth_xy: np.ndarray, offset_m: float, seed: int) -> np.ndarray:
    """Return the initial mean: ``offset_m`` from ``truth_xy (2,)`` in a seeded direction."""
    theta = np.random.default_rng([seed, 1300]).uniform(0.0, 2.0 * np.pi)
    return np.asarray(truth_xy, float) + offset_m * np.array([np.cos(theta), np.sin(theta)])


def likelihood_map(loc: Localizer, base, centre, radius_m: float, spacing_m: float,
                   heading_yaw: float) -> dict:
    """
    Similarity of one frame at every grid point around ``centre (2,)`` (the network's view).

    Points every ``spacing_m`` within ``radius_m`` (clipped to the DB), all with heading
    ``heading_yaw``. Returns ``xs (W,)``, ``ys (H,)``, ``sim (H, W)`` (NaN outside the DB) and
    the log-likelihood the measurement model gives it. Diagnoses a non-converging filter.
    """
    xmin, ymin, xmax, ymax = loc.db.bounds
    cx, cy = (float(v) for v in centre)
    xs = np.arange(max(xmin, cx - radius_m), min(xmax, cx + radius_m), spacing_m) + spacing_m / 2
    ys = np.arange(max(ymin, cy - radius_m), min(ymax, cy + radius_m), spacing_m) + spacing_m / 2
    gx, gy = np.meshgrid(xs, ys)
    sim = loc.similarity_at(base, np.column_stack([gx.ravel(), gy.ravel()]), heading_yaw)
    return {'xs': xs, 'ys': ys, 'sim': sim.reshape(gx.shape)}


def _diagnose(loc, image, K, truth, k: int, out: Path | None, cfg: EvalConfig) -> dict:
    base = loc.ground_base(image, K)
    heading = loc.motion.heading() or 0.0
    lm = likelihood_map(loc, base, truth, cfg.diagnose_radius_m, cfg.diagnose_spacing_m,
                        heading)
    ids, _ = loc.db.locate(np.asarray(truth, float)[None])
    s_true = _sim_at(loc, base, truth, heading) if ids[0] >= 0 else float('nan')
    sim = lm['sim'][np.isfinite(lm['sim'])]
    info = {'update': k, 'sim_at_truth': s_true, 'sim_max': float(np.max(sim)),
            'sim_median': float(np.median(sim)),
            'fraction_above_truth': float(np.mean(sim > s_true)) if np.isfinite(s_true) else None,
            'points': int(sim.size)}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(out / f'likelihood_map_{k:03d}.npz', **lm, truth=np.asarray(truth))
        from rewag_ros.evaluation.plots import plot_likelihood_map
        plot_likelihood_map(lm, truth, loc.db, loc.measurement, out / f'likelihood_{k:03d}.png',
                            info)
    return info


def _sim_at(loc, base, xy, heading) -> float:
    return float(loc.similarity_at(base, np.asarray(xy, float)[None], heading)[0])


def replay(loc: Localizer, bag_path: Path, cfg: EvalConfig, progress: bool = True,
           diag_dir: Path | None = None) -> dict:
    """Feed a bag through ``loc``; return per-update arrays (estimates, truth, timings, ...)."""
    from tqdm import tqdm

    from rewag_ros.evaluation.bag_inputs import BagInputs
    inputs = BagInputs(bag_path, cfg, loc.db.geo_origin, loc.model.cfg)
    bag = inputs.bag
    h_t, h_yaw = inputs.heading_t, inputs.heading_yaw
    events = [(float(t), 0, i) for i, t in enumerate(bag.odom_t)]
    events += [(float(t), 1, i) for i, t in enumerate(h_t)]
    events.sort()
    ev = 0
    rec: dict[str, list] = {k: [] for k in ('t', 'est', 'cov', 'spread', 'ess', 'truth',
                                            'update_s', 'base_s', 'total_s', 'converged',
                                            'state', 'evidence', 'check_s', 'checked')}
    initialised = False
    ideal: IdealPosterior | None = None
    bar = tqdm(total=len(bag.frame_t), desc=f'replay {bag_path.name}', unit='frame',
               disable=not progress)
    for t_f, image, K in inputs.frames():
        bar.update(1)
        while ev < len(events) and events[ev][0] <= t_f + 1e-9:
            t, kind, i = events[ev]
            if kind == 0:
                loc.add_odometry(t, *inputs.odom_pose[i])   # yaw: + the camera's mount
            else:
                loc.set_heading(t, float(h_yaw[i]))
            ev += 1
        if not loc.should_update():
            continue
        truth = inputs.truth_at([t_f])[0]
        if not initialised:
            if cfg.init == 'uniform':
                loc.initialize_uniform()
            elif cfg.init == 'pose':
                loc.initialize_pose(truth)
            else:
                mean = init_mean(truth, cfg.init_offset_m, loc.cfg.seed)
                loc.initialize_gaussian(mean, np.eye(2) * cfg.init_std_m ** 2)
                if cfg.ideal_posterior:
                    ideal = IdealPosterior(cfg.ideal, loc, mean, cfg.init_std_m)
            initialised = True
        if ideal is not None:
            ideal.add(loc.ground_base(image, K), truth, loc.motion.heading())
        if len(rec['t']) + 1 in cfg.diagnose_updates:
            rec.setdefault('diagnostics', []).append(
                _diagnose(loc, image, K, truth, len(rec['t']) + 1, diag_dir, cfg))
        est = loc.update(image, K, t_f)
        tm = loc.last_timing
        for key, val in (('t', t_f), ('est', est.mean), ('cov', est.cov), ('spread', est.spread_m),
                         ('ess', est.ess), ('truth', truth), ('update_s', tm['update_s']),
                         ('base_s', tm['base_s']), ('total_s', tm['total_s']),
                         ('converged', est.converged), ('state', est.state),
                         ('evidence', loc.lock.last_evidence),
                         ('check_s', tm.get('mode_check_s', 0.0)),
                         ('checked', 0 if loc.mode_check is None else loc.mode_check.places)):
            rec[key].append(val)
        if cfg.max_updates and len(rec['t']) >= cfg.max_updates:
            break
    bar.close()
    if not rec['t']:
        raise BagError(f'{bag_path}: no update ran (no frames, or no heading before them)')
    diagnostics = rec.pop('diagnostics', [])
    out = {k: np.asarray(v) for k, v in rec.items()}
    out['diagnostics'] = diagnostics
    out['gt_path'] = inputs.truth_xy
    out['inputs'] = inputs.summary()
    out['particles'] = loc.particles.copy()
    out['weights'] = np.exp(loc.log_weights)
    if ideal is not None:
        out['ideal'] = ideal.result(loc.filter.converged_spread_m)
    return out


def evaluate(cfg: EvalConfig, model, db, bag: Path, out: Path, weights: str | None = None,
             progress: bool = True, field_map=None) -> dict:
    """
    Run one bag with one model + DB; write metrics.json and plots into ``out``.

    With ``field_map`` (`rewag_ros.maps.field_map.open_field`) ``model`` is its `FieldGround`.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    loc = Localizer(cfg.localizer, model, db, find_calibration(weights, model.identity),
                    field_map=field_map)
    t0 = time.perf_counter()
    rec = replay(loc, Path(bag), cfg, progress, diag_dir=out if cfg.plots else None)
    wall = time.perf_counter() - t0
    m = run_metrics(rec['est'], rec['truth'], rec['spread'], db.tile_size_m)
    result = {
        **m.to_dict(),
        'variant': 'field' if field_map is not None else model.cfg.variant, 'bag': str(bag),
        'db': str(db.path), 'weights': weights,
        'model_identity': model.identity if field_map is not None else db.model_identity,
        'particles': cfg.localizer.particles,
        'seed': cfg.localizer.seed, 'init_offset_m': cfg.init_offset_m,
        'init_std_m': cfg.init_std_m, 'tile_size_m': db.tile_size_m,
        'converged_final': bool(rec['converged'][-1]),
        'inputs': rec['inputs'],
        'sigma': loc.sigma, 'sigma_source': loc.sigma_source, 'road_prior': loc.road_prior,
        'calibration': None if loc.calibration is None else loc.calibration.to_dict(),
        'lost_count': int(loc.lock.n_lost), 'state': [str(v) for v in rec['state']],
        'lock_evidence': [float(v) for v in rec['evidence']],
        'timings': {'update_given_base': summarize_timings(rec['update_s']),
                    'ground_base': summarize_timings(rec['base_s']),
                    'total': summarize_timings(rec['total_s']),
                    'mode_check': summarize_timings(      # the updates that ran one
                        [s for s, n in zip(rec['check_s'], rec['checked']) if n]),
                    'wall_s': wall},
        'mode_check_places': [int(n) for n in rec['checked']],
        'update_t': [float(v) for v in rec['t']],
        'update_ms': [float(v * 1e3) for v in rec['total_s']],
        'estimate_xy': rec['est'].tolist(), 'truth_xy': rec['truth'].tolist(),
        'ess': [float(v) for v in rec['ess']],
        'diagnostics': rec['diagnostics'],
    }
    if 'ideal' in rec:
        result['ideal_posterior'] = rec['ideal']
    (out / 'metrics.json').write_text(json.dumps(result, indent=1))
    dump_config(cfg, out / 'eval_config.yaml')
    if cfg.plots:
        from rewag_ros.evaluation.plots import plot_run
        plot_run(rec, db, out, title=f'{model.cfg.variant}: {Path(bag).name} (truth: '
                 f'{rec["inputs"]["ground_truth"]["topic"]})')
        if 'ideal' in rec:
            from rewag_ros.evaluation.plots import plot_ideal
            plot_ideal(rec, out / 'ideal_posterior.png', title=f'{model.cfg.variant}: '
                       f'{Path(bag).name}, filter seed {cfg.localizer.seed}')
    return result


def table_markdown(results: list[dict]) -> str:
    """Markdown table (as the paper's Tables I/II): one row per (bag, variant)."""
    lines = [('| drive | variant | final error (m) | final std (m) | converged after (updates) '
              '| localized after (updates) | wrong lock | mean error (m) | updates '
              '| median update (ms) |'),
             '|---|---|---:|---:|---:|---:|---|---:|---:|---:|']
    for r in results:
        conv = '—' if r['converged_step'] is None else str(r['converged_step'])
        med = r['timings']['total']['median_ms']
        loc = '**no**' if r['localized_step'] is None else str(r['localized_step'])
        wrong = f'**yes** ({r["wrong_lock_updates"]})' if r['wrong_lock'] else 'no'
        lines.append(f'| {Path(r["bag"]).name} | {r["variant"]} | {r["final_error_m"]:.1f} | '
                     f'{r["final_std_m"]:.1f} | {conv} | {loc} | {wrong} | '
                     f'{r["mean_error_m"]:.1f} | {r["steps"]} | {med:.0f} |')
    n_wrong = sum(bool(r['wrong_lock']) for r in results)
    n_loc = sum(r['localized_step'] is not None for r in results)
    lines.append(f'\n{n_loc} of {len(results)} runs localized; {n_wrong} with a wrong lock '
                 '(spread below one tile while more than one tile off, at some update).')
    return '\n'.join(lines) + '\n'


def evaluate_all(cfg: EvalConfig, runs: list[tuple[str, object, object, str | None]],
                 bags: list[Path], out: Path, inits: list[tuple[float, float]] | None = None,
                 progress: bool = True) -> list[dict]:
    """
    Evaluate every ``(variant, model, db, weights[, field_map])`` on every bag; write table.md.

    ``inits`` gives each bag its own ``(init_offset_m, init_std_m)``; every run's folder holds
    the ``eval_config.yaml`` it ran with, and the report folder one only when all runs shared it.
    """
    out = Path(out)
    results = []
    for bi, bag in enumerate(bags):
        c = cfg
        if inits is not None:
            c = replace(cfg, init_offset_m=inits[bi][0], init_std_m=inits[bi][1])
        for variant, model, db, weights, *field_map in runs:
            sub = out if len(runs) * len(bags) == 1 else out / f'{Path(bag).name}_{variant}'
            results.append(evaluate(c, model, db, bag, sub, weights, progress, *field_map))
    (out / 'table.md').write_text(table_markdown(results))
    (out / 'summary.json').write_text(json.dumps(
        [{k: r[k] for k in ('bag', 'variant', 'final_error_m', 'final_std_m', 'mean_error_m',
                            'converged_step', 'localized', 'localized_step', 'wrong_lock',
                            'wrong_lock_updates', 'steps', 'sigma', 'sigma_source',
                            'road_prior', 'init_offset_m', 'seed', 'weights', 'db')}
         for r in results],
        indent=1))
    if inits is None:   # every run ran cfg; per-bag starts: each run's own file is in its folder
        dump_config(cfg, out / 'eval_config.yaml')
    return results


__all__ = ['EvalConfig', 'evaluate', 'evaluate_all', 'init_mean', 'replay', 'table_markdown']
