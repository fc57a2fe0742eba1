"""
The bundled demo (``rewag demo`` / ``make demo``): a live geolocalizer run over loopback DDS.

Steps (fixed seeds, everything cached so a second run skips straight to step 4):

1. a procedural World (``data/demo/world``, seed `DemoConfig.world_seed`),
2. its tile DB embedded by the shipped weights (``data/demo/db``; rebuilt if it was made by
   other weights); with other ``--weights``, their own DB in ``<out>/db``,
3. a held-out drive bag (seed `DemoConfig.drive_seed`, never used for training) in
   ``<out>/drive``,
4. ``geolocalizer`` and ``bag_player`` started as two separate processes on a private
   ``ROS_DOMAIN_ID`` (loopback discovery only, `rewag_ros.tools.live_run`); this process
   listens to ``~/pose`` and prints the error against the bag's ground truth after every
   filter update,
5. final error and convergence step (first update whose RMS spread is below one tile, the same
   definition as ``rewag eval``) -> ``<out>/metrics.json``, the plot ``<out>/demo.png``
   (trajectory over the satellite overview + error/spread curves) and ``demo_config.yaml``.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from rewag_ros.base.config import check_ranges, dump_config, param
from rewag_ros.base.errors import ConfigError, DatabaseError, ModelError, RewagError
from rewag_ros.base.paths import default_paths
from rewag_ros.io.bag_writer import ROLES
from rewag_ros.localization.localizer import LocalizerConfig


@dataclass(frozen=True)
class DemoConfig:
    """What the demo builds and runs."""

    world_seed: int = param(99, 'seed of the held-out world (the shipped model never saw it)')
    world_size_km: float = param(1.0, 'side of the procedural world (km)', (0.2, 40.0))
    drive_seed: int = param(9001, 'seed of the held-out drive (training drives use others)')
    drive_length_m: float = param(1000.0, 'drive length (m)', (10.0, None))
    style: Literal['raw', 'robot'] = param(
        'raw', "the drive's bag: 'raw' (the simulator's topics) or 'robot' (a real robot's: "
        'JPEG CompressedImage of a distorted camera, mounting yaw on /tf_static, magnetometer, '
        'GPS; the node is configured for them)')
    particles: int = param(LocalizerConfig.particles, 'localizer.particles', (1, 10_000_000))
    init_std_m: float | None = param(
        None, 'Gaussian start around the true start with this std (m); unset: uniform over the '
        'whole map (global localization)', (0.0, 1e6))
    init_offset_m: float = param(
        0.0, 'with init_std_m: the Gaussian mean this far from the true start, in a direction '
        'drawn from the filter seed (as rewag eval)', (0.0, 1e6))
    localizer_config: str = param(
        '', 'YAML with a localizer: section (e.g. config/road_prior.yaml) passed to the node as '
        'localizer.* parameters')
    rate: float = param(1.0, 'bag playback speed', (0.01, 100.0))
    filter_seed: int = param(0, 'localizer.seed')
    measurement_sigma: float | None = param(None, 'localizer.measurement_sigma (unset: the '
                                            "node's)", (1e-6, 10.0))
    weights: str = param('', 'weights; empty: the shipped model')
    data_dir: str = param('', 'where world/ and db/ live; empty: the package data/demo')
    startup_timeout_s: float = param(120.0, 'seconds the node may take to become active',
                                     (1.0, None))

    def __post_init__(self):
        check_ranges(self)


def _log(msg: str) -> None:
    print(f'[demo] {msg}', flush=True)


def prepare(cfg: DemoConfig, out: Path) -> tuple[Path, Path, Path]:
    """Do steps 1-3: return (weights, db dir, drive bag dir), created if missing or stale."""
    from rewag_ros.maps.tile_db import TileDatabase
    from rewag_ros.maps.tile_db_builder import build as build_db
    from rewag_ros.model import load_model
    from rewag_ros.sim.drive import DriveConfig
    from rewag_ros.sim.drive import main as drive_main
    from rewag_ros.sim.world import World

    paths = default_paths()
    weights = Path(cfg.weights) if cfg.weights else paths['model']
    if not weights.is_file():
        raise ModelError(f'no weights at {weights}: train them with `rewag train` (or pass '
                         '--weights FILE.safetensors)')
    world_dir, db_dir = paths['demo_world'], paths['demo_db']
    if cfg.data_dir:
        world_dir, db_dir = Path(cfg.data_dir) / 'world', Path(cfg.data_dir) / 'db'
    elif weights.resolve() != paths['model'].resolve():
        db_dir = out / 'db'        # the bundled DB stays the shipped model's
    if not (world_dir / 'world.yaml').is_file():
        _log(f'creating the world (seed {cfg.world_seed}, {cfg.world_size_km} km) in {world_dir}')
        World.procedural(seed=cfg.world_seed, size_km=cfg.world_size_km).save(world_dir)
    world = World.load(world_dir)
    model = load_model(weights)
    try:
        TileDatabase.open(db_dir, model=model)
        _log(f'tile DB {db_dir} matches {weights.name}')
    except DatabaseError as exc:
        _log(f'building the tile DB in {db_dir} ({exc})')
        build_db(world, model, db_dir, weights_path=weights)
    drive = out / 'drive'
    sidecar = drive / 'rewag_drive.yaml'
    want = f'seed: {cfg.drive_seed}'
    if not (sidecar.is_file() and want in sidecar.read_text()
            and f'length_m: {cfg.drive_length_m}' in sidecar.read_text()
            and f'style: {cfg.style}' in sidecar.read_text()):
        if drive.exists():
            import shutil
            shutil.rmtree(drive)
        _log(f'simulating the held-out drive (seed {cfg.drive_seed}, {cfg.drive_length_m} m)')
        drive_main(DriveConfig(seed=cfg.drive_seed, length_m=cfg.drive_length_m,
                               style=cfg.style), world_dir, drive)
    return weights, db_dir, drive


def style_overrides(style: str) -> dict:
    """Node parameters for the topics and sensors of a ``raw`` or ``robot`` style drive."""
    if style == 'raw':
        return {'heading_source': 'compass'}
    from rewag_ros.sim.sensors import MagnetometerConfig
    roles = ROLES['robot']
    return {'image_transport': 'compressed',
            'image_topic': roles['image'].removesuffix('/compressed'),
            'camera_info_topic': roles['camera_info'], 'odom_topic': roles['odom'],
            'imu_topic': roles['imu'], 'magnetometer_topic': roles['magnetometer'],
            'tf_static_topic': roles['tf_static'], 'heading_source': 'magnetometer',
            'magnetic_declination_rad': MagnetometerConfig().declination_rad}


def localizer_overrides(path: str) -> dict:
    """
    ``{'localizer.<field>': value}`` for the fields a ``localizer:`` YAML sets (empty path: {}).

    The file is read as `rewag eval --config` reads it (unknown keys are refused), so the node
    runs the same setting as the offline evaluation.
    """
    if not path:
        return {}
    from rewag_ros.base.config import load_config, to_dict
    from rewag_ros.evaluation.bag_eval import EvalConfig
    loaded, eval_default = to_dict(load_config(EvalConfig, path)), to_dict(EvalConfig())
    other = [k for k, v in loaded.items() if k != 'localizer' and v != eval_default[k]]
    if other:
        raise ConfigError(f'{path}: the demo passes only the localizer: section to the node; '
                          f'it also sets {other} (use the demo\'s own options for those)')
    return {f'localizer.{k}': v for k, v in loaded['localizer'].items()
            if v != eval_default['localizer'][k]}


def run_live(cfg: DemoConfig, weights: Path, db_dir: Path, drive: Path, out: Path) -> dict:
    """Step 4: node + player as separate processes (`live_run`); returns the per-update records."""
    from rewag_ros.io.bag_reader import read_drive
    from rewag_ros.nodes.conversions import pose_covariance_from_msg, stamp_to_sec
    from rewag_ros.tools.live_run import play_through_node

    bag = read_drive(drive, load_images=False)
    overrides = localizer_overrides(cfg.localizer_config)
    overrides.update({'weights_path': str(weights), 'db_path': str(db_dir),
                      'localizer.particles': cfg.particles, 'localizer.seed': cfg.filter_seed,
                      'diagnostics_period_s': 1.0, **style_overrides(cfg.style)})
    if cfg.measurement_sigma is not None:
        overrides['localizer.measurement_sigma'] = float(cfg.measurement_sigma)
    if cfg.init_std_m is not None:
        from rewag_ros.evaluation.bag_eval import init_mean
        start = init_mean(bag.gt_pose[0, :2], cfg.init_offset_m, cfg.filter_seed)
        overrides.update({'localizer.init_mode': 'gaussian',
                          'localizer.init_mean': [float(v) for v in start],
                          'localizer.init_std_m': float(cfg.init_std_m)})
    rec: dict[str, list] = {'t': [], 'est': [], 'truth': [], 'spread': [], 'wall': []}

    def on_pose(msg):
        t = stamp_to_sec(msg.header.stamp)
        mean, cov = pose_covariance_from_msg(msg)
        truth = bag.gt_at([t])[0, :2]
        spread = float(np.sqrt(max(cov[0, 0] + cov[1, 1], 0.0)))
        err = float(np.hypot(*(mean[:2] - truth)))
        rec['t'].append(t)
        rec['est'].append(mean[:2])
        rec['truth'].append(truth)
        rec['spread'].append(spread)
        rec['wall'].append(time.monotonic())
        print(f'update {len(rec["t"]):4d}  t={t - bag.t0:7.1f} s  estimate=({mean[0]:8.1f}, '
              f'{mean[1]:8.1f})  truth=({truth[0]:8.1f}, {truth[1]:8.1f})  '
              f'error={err:7.1f} m  spread={spread:7.1f} m', flush=True)

    roles = ROLES[cfg.style]
    final_diag = play_through_node(
        drive, [roles['image'], roles['odom']], overrides, out, on_pose, rate=cfg.rate,
        monitor='demo_monitor', startup_timeout_s=cfg.startup_timeout_s, log=_log)
    out_rec = {k: np.asarray(v) for k, v in rec.items()}
    out_rec['gt_path'] = bag.gt_pose[:, :2]
    out_rec['diagnostics'] = final_diag
    out_rec['t0'] = bag.t0
    return out_rec


def plot(rec: dict, db_dir: Path, metrics, png: Path) -> Path:
    """Step 5 plot: trajectory over the DB overview + error and spread per update."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    from rewag_ros.maps.tile_db import TileDatabase

    db = TileDatabase.open(db_dir)
    img, (xmin, ymin, xmax, ymax) = db.overview()
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(13, 6), gridspec_kw={'width_ratios': [1, 1.2]})
    if img is not None:
        ax.imshow(img, extent=(xmin, xmax, ymin, ymax), origin='upper')
    gt, est = rec['gt_path'], rec['est']
    ax.plot(gt[:, 0], gt[:, 1], '-', color='yellow', lw=2, label='ground truth')
    if len(est):
        ax.plot(est[:, 0], est[:, 1], '.-', color='red', ms=4, lw=1, label='geolocalizer ~/pose')
        ax.plot(*est[-1], 'o', mfc='none', mec='red', ms=12)
    ax.plot(*gt[0], 'o', color='lime', label='start')
    ax.set_xlim(xmin, xmax)
    ax.set_ylim(ymin, ymax)
    ax.set_xlabel('east (m)')
    ax.set_ylabel('north (m)')
    ax.legend(loc='lower left', fontsize=8)
    ax.set_title('trajectory (map frame)')
    steps = np.arange(1, len(metrics.error_m) + 1)
    bx.semilogy(steps, np.maximum(metrics.error_m, 0.1), '-', color='red', label='error (m)')
    bx.semilogy(steps, np.maximum(metrics.std_m, 0.1), '--', color='gray',
                label='RMS spread (m)')
    bx.axhline(db.tile_size_m, color='k', lw=0.8, ls=':', label='one tile')
    if metrics.converged_step:
        bx.axvline(metrics.converged_step, color='green', lw=1,
                   label=f'converged (update {metrics.converged_step})')
    bx.set_xlabel('filter update')
    bx.set_ylabel('metres')
    bx.grid(True, which='both', alpha=0.3)
    bx.legend(fontsize=8)
    bx.set_title(f'final error {metrics.final_error_m:.1f} m after {metrics.steps} updates')
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return png


def main(cfg: DemoConfig, out: Path) -> Path:
    """Run the whole demo into ``out``; return the plot path."""
    from rewag_ros.evaluation.metrics import run_metrics
    from rewag_ros.maps.tile_db import TileDatabase

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    dump_config(cfg, out / 'demo_config.yaml')
    t0 = time.monotonic()
    weights, db_dir, drive = prepare(cfg, out)
    t1 = time.monotonic()
    _log(f'data ready in {t1 - t0:.0f} s; playing {drive} into the geolocalizer')
    rec = run_live(cfg, weights, db_dir, drive, out)
    if not len(rec['t']):
        raise RewagError(f'no pose was published; see {out}/geolocalizer.log')
    tile = TileDatabase.open(db_dir).tile_size_m
    m = run_metrics(rec['est'], rec['truth'], rec['spread'], tile)
    png = plot(rec, db_dir, m, out / 'demo.png')
    d = rec['diagnostics']
    result = {**m.to_dict(), 'update_t': (rec['t'] - rec['t0']).tolist(),
              'estimate_xy': rec['est'].tolist(), 'truth_xy': rec['truth'].tolist(),
              'diagnostics': d, 'weights': str(weights), 'db': str(db_dir),
              'drive': str(drive), 'prepare_s': t1 - t0, 'live_s': time.monotonic() - t1}
    (out / 'metrics.json').write_text(json.dumps(result, indent=1))
    conv = (f'update {m.converged_step}' if m.converged_step else 'never (spread stayed '
            f'above {tile:.0f} m)')
    after = m.mean_error_after_convergence_m
    after = '' if after is None else f'; mean error after convergence {after:.1f} m'
    _log(f'final error {m.final_error_m:.1f} m (spread {m.final_std_m:.1f} m) after '
         f'{m.steps} updates; converged: {conv}{after}')
    _log(f"node: {d.get('frames_used', '?')} frames used of {d.get('frames_received', '?')}, "
         f"median update {d.get('update_median_s', '?')} s, latency max "
         f"{d.get('latency_max_s', '?')} s, rejected {d.get('rejected_total', '?')}")
    _log(f'plot: {png}   metrics: {out / "metrics.json"}   total {time.monotonic() - t0:.0f} s')
    return png
