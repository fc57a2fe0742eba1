"""
Kidnapped robot, live: a kidnap bag played into the geolocalizer node over loopback DDS.

``python -m rewag_ros.tools.live_kidnap --bag KIDNAP_BAG --db DB --seed S --out DIR`` plays a
bag made by ``rewag sim kidnap-bag`` (drive A, then drive B elsewhere, with continuous stamps
and odometry: nothing but the camera tells the node that it was carried away) through
``bag_player`` into ``geolocalizer``, both child processes on a private ROS domain, as
``rewag demo`` does (`rewag_ros.tools.live_run`). The node runs its defaults (particles, the
calibration next to the weights) except the filter seed and the given ``--param`` overrides.

This process records every ``~/pose`` and the ``localization`` state of ``/diagnostics``
(``global_search | tracking | lost``; the state of update ``k`` is that of the first
diagnostics message counting ``filter_updates >= k``), scores each pose against the bag's
ground truth at the pose stamp, and writes ``live_kidnap.json`` (per update: error, reported
spread, state; the switch, the first ``lost`` after it, and ``relocalized_after``: the number
of updates from the switch until the error stays below ``--threshold-m`` to the end) and
``live_kidnap.png`` (error and spread per update, orange where the state is lost, red at the
switch).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import yaml

from rewag_ros.base.errors import BagError, RewagError

STATE_KEY = 'localization'


def _parse_param(text: str) -> tuple[str, object]:
    name, sep, value = text.partition('=')
    if not sep or not name:
        raise argparse.ArgumentTypeError(f'expected NAME=VALUE, got {text!r}')
    return name, yaml.safe_load(value)


def _states(diags: list[tuple[int, str]], n: int) -> tuple[list[str], list[bool]]:
    """State of updates ``1..n`` from ``(filter_updates, state)`` diagnostics, and exactness."""
    states, exact, j = [], [], 0
    for k in range(1, n + 1):
        while j < len(diags) and diags[j][0] < k:
            j += 1
        if j < len(diags):
            states.append(diags[j][1])
            exact.append(diags[j][0] == k)
        else:
            states.append('')
            exact.append(False)
    return states, exact


def summarize(t, err, spread, states, switch_t: float, threshold_m: float) -> dict:
    """Numbers of one kidnap run: before the switch, the first ``lost``, re-localization."""
    t, err = np.asarray(t, float), np.asarray(err, float)
    switch = int(np.searchsorted(t, switch_t - 1e-3))       # updates of drive A
    after = err[switch:]
    bad = np.flatnonzero(~(after < threshold_m))
    back = None
    if after.size and after[-1] < threshold_m:
        back = int(bad[-1]) + 2 if bad.size else 1
    lost = [k for k in range(switch, len(states)) if states[k] == 'lost']
    return {'switch_update': switch, 'switch_t': float(switch_t), 'threshold_m': threshold_m,
            'error_before_switch_m': float(err[switch - 1]) if switch else None,
            'first_lost_update': lost[0] + 1 if lost else None,
            'first_lost_after_switch': lost[0] - switch + 1 if lost else None,
            'lost_updates_after_switch': len(lost),
            'relocalized_after': back,
            'final_error_m': float(err[-1]) if err.size else None,
            'final_spread_m': float(spread[-1]) if len(spread) else None,
            'updates': int(err.size)}


def run_live(bag_dir: Path, db_dir: Path, weights: Path, out: Path, seed: int,
             params: dict, rate: float, startup_timeout_s: float = 300.0) -> dict:
    """Play the kidnap bag into the node; return the per-update records and the diagnostics."""
    from rewag_ros.io.bag_reader import read_drive
    from rewag_ros.io.bag_writer import ROLES
    from rewag_ros.nodes.conversions import pose_covariance_from_msg, stamp_to_sec
    from rewag_ros.nodes.diagnostics import values_of
    from rewag_ros.tools.demo import style_overrides
    from rewag_ros.tools.live_run import play_through_node

    bag = read_drive(bag_dir, load_images=False)
    style = bag.config.get('bag', {}).get('style', 'raw')
    overrides = {'weights_path': str(weights), 'db_path': str(db_dir), 'localizer.seed': seed,
                 'diagnostics_period_s': 0.1, **style_overrides(style), **params}
    rec: dict[str, list] = {'t': [], 'est': [], 'truth': [], 'spread': [], 'wall': []}
    diags: list[tuple[int, str]] = []

    def on_pose(msg):
        t = stamp_to_sec(msg.header.stamp)
        mean, cov = pose_covariance_from_msg(msg)
        truth = bag.gt_at([t])[0, :2]
        rec['t'].append(t)
        rec['est'].append([float(v) for v in mean[:2]])
        rec['truth'].append([float(v) for v in truth])
        rec['spread'].append(float(np.sqrt(max(cov[0, 0] + cov[1, 1], 0.0))))
        rec['wall'].append(time.monotonic())
        print(f'update {len(rec["t"]):4d}  t={t - bag.t0:7.1f} s  error='
              f'{float(np.hypot(*(mean[:2] - truth))):7.1f} m  spread={rec["spread"][-1]:7.1f} m'
              f"  {diags[-1][1] if diags else ''}", flush=True)

    def on_diag(msg):
        v = values_of(msg)
        if STATE_KEY in v and 'filter_updates' in v:
            diags.append((int(v['filter_updates']), v[STATE_KEY]))

    roles = ROLES[style]
    final = play_through_node(
        bag_dir, [roles['image'], roles['odom']], overrides, out, on_pose, rate=rate,
        monitor='kidnap_monitor', on_diagnostics=on_diag, diagnostics_qos=50,
        startup_timeout_s=startup_timeout_s, play_timeout_s=7200.0, settle_s=5.0,
        settle_timeout_s=60.0, linger_s=0.5,
        log=lambda m: print(f'[live_kidnap] {m}', flush=True))
    return {**rec, 'diags': diags, 'final_diagnostics': final, 't0': bag.t0,
            'overrides': overrides}


def run(bag_dir: Path, db_dir: Path, weights: Path, out: Path, seed: int = 1,
        params: dict | None = None, rate: float = 1.0, threshold_m: float | None = None) -> dict:
    """Measure one live kidnap run; write ``live_kidnap.json`` and ``live_kidnap.png``."""
    from rewag_ros.io.bag_reader import read_drive
    from rewag_ros.maps.tile_db import TileDatabase
    bag_dir, out = Path(bag_dir), Path(out)
    kidnap = read_drive(bag_dir, load_images=False).config.get('kidnap')
    if not kidnap or 'switch_t' not in kidnap:
        raise BagError(f'{bag_dir} is not a kidnap bag (no kidnap: section in its '
                       "rewag_drive.yaml); make one with 'rewag sim kidnap-bag'")
    if threshold_m is None:
        threshold_m = float(TileDatabase.open(db_dir).tile_size_m)
    out.mkdir(parents=True, exist_ok=True)
    rec = run_live(bag_dir, Path(db_dir), Path(weights), out, seed, dict(params or {}), rate)
    if not rec['t']:
        raise RewagError(f'no pose was published; see {out}/geolocalizer.log')
    err = np.hypot(*(np.asarray(rec['est']) - np.asarray(rec['truth'])).T)
    states, exact = _states(rec['diags'], len(err))
    result = {**summarize(rec['t'], err, rec['spread'], states, float(kidnap['switch_t']),
                          threshold_m),
              'bag': str(bag_dir), 'kidnap': kidnap, 'db': str(db_dir), 'weights': str(weights),
              'seed': seed, 'rate': rate, 'node_overrides': rec['overrides'],
              'final_diagnostics': rec['final_diagnostics'],
              'update_t': (np.asarray(rec['t']) - rec['t0']).tolist(),
              'error_m': err.tolist(), 'spread_m': rec['spread'], 'state': states,
              'state_exact': exact, 'estimate_xy': rec['est'], 'truth_xy': rec['truth']}
    (out / 'live_kidnap.json').write_text(json.dumps(result, indent=1))
    plot(result, out / 'live_kidnap.png')
    return result


def plot(r: dict, path: Path) -> Path:
    """Error and spread per update; orange: state lost; red: the switch."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    k = np.arange(1, len(r['error_m']) + 1)
    fig, ax = plt.subplots(figsize=(10, 4.5))
    for i, s in enumerate(r['state']):
        if s == 'lost':
            ax.axvspan(i + 0.5, i + 1.5, color='orange', alpha=0.35, lw=0)
    ax.semilogy(k, np.maximum(r['error_m'], 0.1), '-', color='tab:blue', label='error (m)')
    ax.semilogy(k, np.maximum(r['spread_m'], 0.1), '--', color='gray', label='spread (m)')
    ax.axhline(r['threshold_m'], color='k', lw=0.6, ls=':', label='threshold')
    ax.axvline(r['switch_update'] + 0.5, color='red', label='kidnapped (switch)')
    back = r['relocalized_after']
    back = f"re-localized after {back} updates" if back else 'not re-localized'
    ax.set_title(f"live kidnap, filter seed {r['seed']}: lost after "
                 f"{r['first_lost_after_switch']} updates; {back}")
    ax.set_xlabel('filter update (orange: state lost)')
    ax.set_ylabel('metres')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def main(argv: list[str] | None = None) -> int:
    """Command line of the module docstring."""
    from rewag_ros.base.paths import default_paths
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    p.add_argument('--bag', type=Path, required=True, help="a 'rewag sim kidnap-bag' bag")
    p.add_argument('--db', type=Path, required=True, help='tile DB of the world')
    p.add_argument('--weights', type=Path, default=None, help='weights (default: shipped)')
    p.add_argument('--seed', type=int, default=1, help='filter seed (localizer.seed)')
    p.add_argument('--rate', type=float, default=1.0, help='bag playback speed')
    p.add_argument('--threshold-m', type=float, default=None,
                   help='re-localized: error below this to the end (default: one DB tile)')
    p.add_argument('--param', type=_parse_param, action='append', default=[],
                   metavar='NAME=VALUE', help='extra node parameter (dotted), repeatable')
    p.add_argument('--out', type=Path, required=True, help='output directory')
    ns = p.parse_args(argv)
    weights = ns.weights or default_paths()['model']
    try:
        r = run(ns.bag, ns.db, weights, ns.out, ns.seed, dict(ns.param), ns.rate,
                ns.threshold_m)
    except RewagError as exc:
        print(f'error: {exc}')
        return 1
    before = r['error_before_switch_m']
    print(f"[live_kidnap] {r['switch_update']} updates before the switch (error "
          f"{before if before is None else round(before, 1)} m); first lost "
          f"{r['first_lost_after_switch']} updates after it; re-localized after "
          f"{r['relocalized_after']} updates; final error {r['final_error_m']:.1f} m of "
          f"{r['updates']} updates; wrote {ns.out}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
