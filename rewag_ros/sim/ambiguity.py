"""
How ambiguous is a world? Naive single-frame retrieval of 90 deg ground frames over all tiles.

Two naive descriptors are scored against every tile of a non-overlapping ``tile_size_m`` grid:

* ``histogram``: HSV colour histogram of the whole frame vs the tile (chi-square distance);
* ``polar``: the tile re-projected into the camera (ground plane, known compass heading, camera
  assumed at the tile centre) compared pixel by pixel (mean squared RGB difference) with the
  frame's ground region (the classic polar-transform baseline, without learning);
* ``polar_centred`` (sanity check of the same descriptor): a tile rendered exactly centred on the
  camera, ranked among all grid tiles; shows the descriptor works when perfectly aligned.

A world that such descriptors already solve is too easy to train a matcher on; the result
(recall@1/@5/@1 %, median rank, chance level) goes into the simulator README.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from rewag_ros.maps.tile_grid import TileGrid
from rewag_ros.sim.config import CameraConfig
from rewag_ros.sim.world import World


def _hsv_hist(img: np.ndarray) -> np.ndarray:
    hsv = cv2.cvtColor(img, cv2.COLOR_RGB2HSV)
    h = cv2.calcHist([hsv], [0, 1, 2], None, [12, 4, 4], [0, 180, 0, 256, 0, 256]).ravel()
    return h / max(h.sum(), 1.0)


def ground_points(cam: CameraConfig, max_dist_m: float, step_px: int = 4):
    """Pixel (rows, cols) of the frame's ground region and their (forward, right) metres."""
    f = 0.5 * cam.width / np.tan(np.deg2rad(cam.hfov_deg) / 2.0)
    cy = cam.height / 2.0
    r_min = int(np.ceil(cy + f * cam.height_m / max_dist_m))
    rows = np.arange(r_min, cam.height, step_px)
    cols = np.arange(step_px // 2, cam.width, step_px)
    rr, cc = np.meshgrid(rows, cols, indexing='ij')
    fwd = f * cam.height_m / (rr + 0.5 - cy)
    right = fwd * (cc + 0.5 - cam.width / 2.0) / f
    return rr.ravel(), cc.ravel(), fwd.ravel(), right.ravel()


def measure_ambiguity(world: World, queries: int = 200, tile_size_m: float = 60.0,
                      sat_px: int = 64, seed: int = 0, max_dist_m: float = 20.0) -> dict:
    """Rank of the true tile for ``queries`` random on-road frames with both descriptors."""
    rng = np.random.default_rng(seed)
    grid = TileGrid.covering(*world.bounds, tile_size_m)
    T = grid.num_tiles
    cam = world.camera_cfg
    tiles = np.empty((T, sat_px, sat_px, 3), np.uint8)
    for t in tqdm(range(T), desc='tiles', unit='tile'):
        x0, y0, x1, y1 = grid.tile_bounds(grid.ij_of_flat([t]))[0]
        tiles[t] = world.render_satellite(x0, y0, x1, y1, sat_px)
    tile_hist = np.stack([_hsv_hist(t) for t in tiles])
    tiles_f = tiles.reshape(T, -1, 3).astype(np.float32)
    rr, cc, fwd, right = ground_points(cam, max_dist_m)
    net = world.road_network()
    a, b = net.segments()
    length = net.edge_length_m()
    ranks = {'histogram': [], 'polar': [], 'polar_centred': []}
    xmin, ymin, xmax, ymax = grid.bounds
    done = 0
    pbar = tqdm(total=queries, desc='queries', unit='frame')
    while done < queries:
        e = int(rng.choice(net.num_edges, p=length / length.sum()))
        p = a[e] + rng.uniform() * (b[e] - a[e])
        if not (xmin + 1 < p[0] < xmax - 1 and ymin + 1 < p[1] < ymax - 1):
            continue
        yaw = float(np.arctan2(*(b[e] - a[e])[::-1]) + np.pi * rng.integers(0, 2))
        img = world.render_ground(p[0], p[1], yaw, cam, key=done)
        true = int(grid.flat_index(p[None])[0])
        # histogram descriptor
        hq = _hsv_hist(img)
        chi = ((tile_hist - hq) ** 2 / (tile_hist + hq + 1e-9)).sum(1)
        ranks['histogram'].append(int((chi < chi[true]).sum()) + 1)
        # polar descriptor: tile sampled where the frame's ground pixels hit the ground
        c, s = np.cos(yaw), np.sin(yaw)
        dx = fwd * c + right * s                  # right = (sin yaw, -cos yaw)
        dy = fwd * s - right * c
        mpp = tile_size_m / sat_px
        col = np.clip(((dx + tile_size_m / 2) / mpp).astype(int), 0, sat_px - 1)
        row = np.clip(((tile_size_m / 2 - dy) / mpp).astype(int), 0, sat_px - 1)
        proj = tiles_f[:, row * sat_px + col]     # (T, P, 3)
        q = cv2.blur(img, (4, 4)).astype(np.float32)[rr, cc]
        dist = ((proj - q[None]) ** 2).mean(axis=(1, 2))
        ranks['polar'].append(int((dist < dist[true]).sum()) + 1)
        h = tile_size_m / 2
        centred = world.render_satellite(p[0] - h, p[1] - h, p[0] + h, p[1] + h, sat_px)
        dc = ((centred.reshape(-1, 3)[row * sat_px + col].astype(np.float32) - q) ** 2).mean()
        ranks['polar_centred'].append(int((dist < dc).sum()) + 1)
        done += 1
        pbar.update(1)
    pbar.close()
    out = {'tiles': T, 'queries': queries, 'tile_size_m': tile_size_m, 'sat_px': sat_px,
           'world_bounds': list(world.bounds), 'chance_recall_at_1': 1.0 / T}
    for name, r in ranks.items():
        r = np.asarray(r)
        out[name] = {'recall_at_1': float(np.mean(r <= 1)), 'recall_at_5': float(np.mean(r <= 5)),
                     'recall_at_1pct': float(np.mean(r <= max(1, T // 100))),
                     'median_rank': float(np.median(r)), 'ranks': r.tolist()}
    return out


def write_report(result: dict, out_dir: str | Path) -> Path:
    """Write ``ambiguity.json`` and ``ambiguity.png`` (rank histograms) into ``out_dir``."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / 'ambiguity.json').write_text(json.dumps(result, indent=2))
    fig, ax = plt.subplots(figsize=(6, 4))
    bins = np.logspace(0, np.log10(result['tiles']) + 0.01, 30)
    for name in ('histogram', 'polar', 'polar_centred'):
        r = result[name]
        ax.hist(r['ranks'], bins=bins, alpha=0.6,
                label=f"{name}: R@1 {r['recall_at_1']:.1%}, median rank {r['median_rank']:.0f}")
    ax.set_xscale('log')
    ax.set_xlabel(f"rank of the true tile among {result['tiles']}")
    ax.set_ylabel('frames')
    ax.set_title('naive single-frame retrieval (lower rank = easier world)')
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / 'ambiguity.png', dpi=100)
    plt.close(fig)
    return out / 'ambiguity.png'
