"""
Contact sheet of a drive: satellite map with the route and a few frames on their tiles.

Left: the satellite map of the route's bounding box with the true route (frames as dots, start
green, end red), the dead-reckoned odometry anchored at the true start pose (dashed: shows the
drift) and the selected frames numbered. Right: for each selected frame, the satellite tile
(``tile_size_m`` grid anchored at the world's south-west corner) with the camera position and its
field-of-view wedge drawn, and below it the camera image.

`render_contact_sheet(bag, satellite, out_png, ...)` takes any ``satellite(xmin, ymin, xmax, ymax,
px) -> (px, px, 3) uint8`` (north-up) so it works without a World; `make_contact_sheet` reads
the bag and its World.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rewag_ros.base.config import check_ranges, param
from rewag_ros.base.errors import BagError, ShapeError
from rewag_ros.base.frames import rotation_2d
from rewag_ros.io.bag_reader import DriveBag, read_drive

SatelliteFn = Callable[[float, float, float, float, int], np.ndarray]


@dataclass(frozen=True)
class ContactSheetConfig:
    """Layout of a contact sheet."""

    n_frames: int = param(4, 'camera frames shown with their satellite tiles', (1, None))
    tile_size_m: float = param(60.0, 'side of the satellite tile shown per frame (m)',
                               (1e-3, None))
    map_px: int = param(768, 'side of the route map (px)', (16, None))
    tile_px: int = param(256, 'side of a satellite tile (px)', (16, None))
    margin_m: float = param(40.0, 'map margin around the route (m)', (0.0, None))
    wedge_radius_m: float = param(25.0, 'length of the camera field-of-view wedges (m)',
                                  (0.0, None))
    dpi: int = param(100, 'figure resolution', (10, None))

    def __post_init__(self):
        """Reject sizes outside the fields' ranges."""
        check_ranges(self)


def camera_wedge(x: float, y: float, yaw: float, hfov_deg: float, radius_m: float,
                 n: int = 24) -> np.ndarray:
    """
    Polygon ``(n + 2, 2)`` of the camera's horizontal field of view in the map frame.

    Apex at the camera, arc of ``radius_m`` from yaw - hfov/2 to yaw + hfov/2 (ENU, CCW).
    """
    half = np.deg2rad(hfov_deg) / 2.0
    ang = yaw + np.linspace(-half, half, n)
    arc = np.column_stack([x + radius_m * np.cos(ang), y + radius_m * np.sin(ang)])
    apex = np.array([[x, y]])
    return np.concatenate([apex, arc, apex])


def hfov_from_K(K: np.ndarray, width: int) -> float:
    """Horizontal field of view (deg) of a pinhole camera ``K (3, 3)`` with ``width`` px."""
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise ShapeError(f'K must be (3, 3), got {K.shape}')
    return float(np.rad2deg(2.0 * np.arctan2(0.5 * width, K[0, 0])))


def _odom_in_map(bag: DriveBag) -> np.ndarray:
    """Odometry positions anchored at the true start pose: (M, 2) in the map frame."""
    if not len(bag.odom_pose) or not len(bag.gt_pose):
        return np.zeros((0, 2))
    start = bag.gt_at(bag.odom_t[:1])[0]
    return start[:2] + np.einsum('ij,kj->ki', rotation_2d(start[2]), bag.odom_pose[:, :2])


def _square_bounds(xy: np.ndarray, margin: float) -> tuple[float, float, float, float]:
    lo, hi = xy.min(axis=0) - margin, xy.max(axis=0) + margin
    c, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo))
    return c[0] - half, c[1] - half, c[0] + half, c[1] + half


def render_contact_sheet(bag: DriveBag, satellite: SatelliteFn, out_png: str | Path,
                         cfg: ContactSheetConfig | None = None,
                         grid_origin: tuple[float, float] = (0.0, 0.0),
                         title: str = '') -> Path:
    """Draw the contact sheet of ``bag`` (frames must be loaded) into ``out_png``; return it."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    cfg = cfg or ContactSheetConfig()
    if bag.frames is None or len(bag.frames) == 0:
        raise BagError('contact sheet needs the camera frames: read the bag with images')
    out_png = Path(out_png)
    hfov = hfov_from_K(bag.K, bag.image_size[0])
    gt_f = bag.gt_at(bag.frame_t)
    n = min(cfg.n_frames, len(bag.frame_t))
    picks = np.unique(np.round(np.linspace(0, len(bag.frame_t) - 1, n)).astype(int))

    fig = plt.figure(figsize=(7.0 + 3.2 * len(picks), 7.0), dpi=cfg.dpi)
    gs = fig.add_gridspec(2, 2 + len(picks), width_ratios=[1.1, 1.1] + [1.0] * len(picks))
    ax = fig.add_subplot(gs[:, :2])
    x0, y0, x1, y1 = _square_bounds(bag.gt_pose[:, :2], cfg.margin_m)
    ax.imshow(satellite(x0, y0, x1, y1, cfg.map_px), extent=(x0, x1, y0, y1), origin='upper')
    ax.plot(bag.gt_pose[:, 0], bag.gt_pose[:, 1], '-', color='yellow', lw=1.6, label='truth')
    odom = _odom_in_map(bag)
    if len(odom):
        ax.plot(odom[:, 0], odom[:, 1], '--', color='magenta', lw=1.0, label='odometry')
    ax.plot(gt_f[:, 0], gt_f[:, 1], '.', color='cyan', ms=3, label='frames')
    ax.plot(*gt_f[0, :2], 'o', color='lime', ms=8, label='start')
    ax.plot(*gt_f[-1, :2], 's', color='red', ms=8, label='end')
    for k, i in enumerate(picks):
        ax.annotate(str(k + 1), gt_f[i, :2], color='white', fontsize=11, weight='bold',
                    xytext=(4, 4), textcoords='offset points')
        ax.add_patch(Polygon(camera_wedge(*gt_f[i], hfov, cfg.wedge_radius_m),
                             closed=True, fc=(1, 1, 0, 0.25), ec='yellow', lw=0.8))
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_xlabel('east (m)')
    ax.set_ylabel('north (m)')
    ax.legend(loc='lower right', fontsize=7, framealpha=0.7)
    ax.set_title(title or f'{bag.path.name}: {len(bag.frame_t)} frames')

    s = cfg.tile_size_m
    for k, i in enumerate(picks):
        x, y, yaw = gt_f[i]
        ix, iy = np.floor((x - grid_origin[0]) / s), np.floor((y - grid_origin[1]) / s)
        tx0, ty0 = grid_origin[0] + ix * s, grid_origin[1] + iy * s
        at = fig.add_subplot(gs[0, 2 + k])
        at.imshow(satellite(tx0, ty0, tx0 + s, ty0 + s, cfg.tile_px),
                  extent=(tx0, tx0 + s, ty0, ty0 + s), origin='upper')
        at.add_patch(Polygon(camera_wedge(x, y, yaw, hfov, cfg.wedge_radius_m), closed=True,
                             fc=(1, 1, 0, 0.3), ec='yellow', lw=1.2))
        at.plot(x, y, 'o', color='red', ms=5)
        at.set_xlim(tx0, tx0 + s)
        at.set_ylim(ty0, ty0 + s)
        at.set_title(f'{k + 1}: tile ({int(ix)}, {int(iy)})  t={bag.frame_t[i] - bag.t0:.1f}s',
                     fontsize=8)
        at.tick_params(labelsize=6)
        ai = fig.add_subplot(gs[1, 2 + k])
        ai.imshow(bag.frames[i])
        ai.set_title(f'{k + 1}: yaw {np.rad2deg(yaw):.0f} deg (ENU), hfov {hfov:.0f} deg',
                     fontsize=8)
        ai.axis('off')
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=cfg.dpi, metadata={'Software': None})
    plt.close(fig)
    return out_png


def tiled_satellite(satellite: SatelliteFn, block_px: int = 256) -> SatelliteFn:
    """Wrap ``satellite`` so large images are rendered in blocks of ``block_px`` (less memory)."""
    def render(xmin: float, ymin: float, xmax: float, ymax: float, px: int) -> np.ndarray:
        if px <= block_px:
            return satellite(xmin, ymin, xmax, ymax, px)
        nb = int(np.ceil(px / block_px))
        bs = int(np.ceil(px / nb))  # equal square blocks; the last ones overhang and are cut
        sx, sy = (xmax - xmin) / px, (ymax - ymin) / px
        out = np.zeros((nb * bs, nb * bs, 3), np.uint8)
        for r in range(nb):          # rows of blocks from the north
            for c in range(nb):      # columns of blocks from the west
                out[r * bs:(r + 1) * bs, c * bs:(c + 1) * bs] = satellite(
                    xmin + c * bs * sx, ymax - (r + 1) * bs * sy,
                    xmin + (c + 1) * bs * sx, ymax - r * bs * sy, bs)
        out = out[:px, :px]
        return out
    return render


def make_contact_sheet(bag_dir: str | Path, world_dir: str | Path | None = None,
                       out_png: str | Path | None = None,
                       cfg: ContactSheetConfig | None = None, world=None) -> Path:
    """Contact sheet of a drive bag with its World (default: the world_dir in the sidecar)."""
    bag = read_drive(bag_dir)
    if world is None:
        from rewag_ros.sim.world import World
        world_dir = world_dir or bag.config.get('world_dir')
        if not world_dir:
            raise BagError(f'{bag_dir}: no world_dir in the sidecar; pass the World directory')
        world = World.load(Path(world_dir))
    xmin, ymin = world.bounds[:2]
    out_png = Path(out_png) if out_png else Path(bag_dir) / 'contact_sheet.png'
    return render_contact_sheet(bag, tiled_satellite(world.render_satellite), out_png, cfg,
                                grid_origin=(float(xmin), float(ymin)))
