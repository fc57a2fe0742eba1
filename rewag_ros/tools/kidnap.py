"""
Kidnapped-robot check: replay drive A, then - without telling the filter - drive B elsewhere.

``python -m rewag_ros.tools.kidnap --weights W --db DB --bag A B --switch K --out DIR`` feeds
the first ``K`` filter updates of bag ``A`` and then bag ``B`` (another place of the same tile
DB) through one `Localizer` (the node's update code path, with the weights' calibration), as
if the robot had been carried there: the odometry baseline is reset at the switch (no motion
is reported for the jump). Per update it records the error against the ground truth of the bag
being played, the reported spread and the lock state; ``kidnap.json`` holds them, the update at
which the monitor said ``lost``, the first update after it that is ``tracking`` again, and how
many updates after the switch the error stayed below one tile to the end
(``relocalized_after``); ``kidnap.png`` plots them. ``--config YAML`` sets the `LocalizerConfig`
fields of its ``localizer:`` section (``--particles`` and ``--seed`` win).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def _feed(loc, bag: Path, max_updates: int, rec: dict, progress: bool) -> None:
    from tqdm import tqdm

    from rewag_ros.base.frames import bearing_deg_to_yaw
    from rewag_ros.io.bag_reader import iter_frames, read_drive
    drive = read_drive(bag, load_images=False)
    ev = sorted([(float(t), 0, i) for i, t in enumerate(drive.odom_t)] +
                [(float(t), 1, i) for i, t in enumerate(drive.compass_t)])
    yaw = bearing_deg_to_yaw(drive.compass_bearing_deg)
    k, n = 0, 0
    for t, image, K in tqdm(iter_frames(bag), total=len(drive.frame_t), unit='frame',
                            desc=f'kidnap {bag.name}', disable=not progress):
        while k < len(ev) and ev[k][0] <= t + 1e-9:
            tt, kind, i = ev[k]
            if kind == 0:
                loc.add_odometry(tt, *drive.odom_pose[i])
            else:
                loc.set_heading(tt, float(yaw[i]))
            k += 1
        if not loc.should_update():
            continue
        est = loc.update(image, K if K is not None else drive.K, t)
        truth = drive.gt_at([t])[0, :2]
        rec['error_m'].append(float(np.hypot(*(est.mean - truth))))
        rec['spread_m'].append(float(est.spread_m))
        rec['state'].append(est.state)
        rec['bag'].append(bag.name)
        n += 1
        if max_updates and n >= max_updates:
            return


def run(weights: Path, db_path: Path, bags: list[Path], switch: int, out: Path,
        particles: int = 30000, seed: int = 0, progress: bool = True,
        config: Path | None = None) -> dict:
    """Replay ``bags[0]`` for ``switch`` updates, then ``bags[1]``; write kidnap.json/png."""
    from rewag_ros.base.config import load_config, replace
    from rewag_ros.localization.calibration import find_calibration
    from rewag_ros.localization.localizer import Localizer, LocalizerConfig
    from rewag_ros.maps.tile_db import TileDatabase
    from rewag_ros.model import load_model
    model = load_model(weights)
    db = TileDatabase.open(db_path, model=model)
    cfg = replace(load_config(LocalizerConfig, config, 'localizer'), particles=particles,
                  seed=seed)
    loc = Localizer(cfg, model, db, find_calibration(weights, model.identity))
    rec: dict[str, list] = {'error_m': [], 'spread_m': [], 'state': [], 'bag': []}
    _feed(loc, bags[0], switch, rec, progress)
    loc.reset_motion_baseline()                 # carried away: no odometry for the jump
    _feed(loc, bags[1], 0, rec, progress)
    err = np.asarray(rec['error_m'])
    after = err[switch:]
    off = np.flatnonzero(~(after < db.tile_size_m))
    back = (int(off[-1]) + 2 if off.size else 1) if after.size and after[-1] < db.tile_size_m \
        else None
    lost = [i + 1 for i, s in enumerate(rec['state']) if s == 'lost' and i >= switch]
    result = {**rec, 'switch_update': switch, 'bags': [str(b) for b in bags],
              'weights': str(weights), 'db': str(db_path), 'particles': particles, 'seed': seed,
              'sigma': loc.sigma, 'sigma_source': loc.sigma_source,
              'error_before_switch_m': float(err[switch - 1]) if switch else None,
              'first_lost_update': lost[0] if lost else None,
              'tracking_again_update': next((i + 1 for i in range(lost[0], len(rec['state']))
                                             if rec['state'][i] == 'tracking'), None)
              if lost else None,
              'relocalized_after': back, 'final_error_m': float(err[-1])}
    out.mkdir(parents=True, exist_ok=True)
    (out / 'kidnap.json').write_text(json.dumps(result, indent=1))
    _plot(result, out / 'kidnap.png', db.tile_size_m)
    return result


def _plot(r: dict, path: Path, tile_m: float) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    k = np.arange(1, len(r['error_m']) + 1)
    fig, ax = plt.subplots(figsize=(9, 4))
    ax.semilogy(k, np.maximum(r['error_m'], 0.1), label='error (m)')
    ax.semilogy(k, r['spread_m'], label='reported spread (m)')
    ax.axhline(tile_m, color='k', lw=0.5)
    ax.axvline(r['switch_update'] + 0.5, color='red', label='kidnapped')
    for i, s in enumerate(r['state']):
        if s == 'lost':
            ax.axvspan(i + 0.5, i + 1.5, color='orange', alpha=0.3, lw=0)
    ax.set_xlabel('update (orange: state lost)')
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Command line of the module docstring."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    p.add_argument('--weights', type=Path, required=True)
    p.add_argument('--db', type=Path, required=True)
    p.add_argument('--bag', type=Path, nargs=2, required=True, metavar=('A', 'B'))
    p.add_argument('--switch', type=int, required=True, help='updates of A before the kidnap')
    p.add_argument('--particles', type=int, default=30000)
    p.add_argument('--seed', type=int, default=0)
    p.add_argument('--out', type=Path, required=True)
    p.add_argument('--config', type=Path, help="YAML whose 'localizer:' section sets "
                   'LocalizerConfig fields')
    ns = p.parse_args(argv)
    import torch
    torch.set_num_threads(1)
    r = run(ns.weights, ns.db, ns.bag, ns.switch, ns.out, ns.particles, ns.seed,
            config=ns.config)
    print(f"error before the switch {r['error_before_switch_m']:.1f} m; lost at update "
          f"{r['first_lost_update']}, tracking again at {r['tracking_again_update']}; "
          f"re-localized {r['relocalized_after']} updates after the switch; final error "
          f"{r['final_error_m']:.1f} m; wrote {ns.out}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
