"""
Drives through the filter on real photographs, over a mosaic of the aerials of real pairs.

No real drive with ground truth is at hand, but real pairs are: a photograph taken at the
centre of its aerial image. `pair_mosaic` lays the aerials of one data set (`rewag pairs
import`: one aerial per pair, the camera at its centre) on a square grid, north up and edge to
edge, in a seeded order, and writes it as a GeoTIFF; `rewag db build` and (for a warp field)
`rewag db field` turn that into a database exactly as for a user's own imagery. A drive
(`tour_paths`) starts at a random place and moves to a neighbouring aerial ``stops - 1`` times
(each leg one aerial side long, driven straight after turning in place, with odometry and
compass noise), and at every stop it turns in place and gives the `Localizer` one update per
photo: crops of the panorama at ``headings`` bearings, or (``look: ahead``) one crop along
the leg, as a forward camera sees it (a perspective-only set: its one photo). The crops have
the camera's field of view (``camera_hfov_deg``, 90° by default) and its intrinsics and can
be pitched (``camera_pitch_deg``), and the map imagery can be made coarser (``imagery_mpp``),
so a user's camera and satellite imagery can be tried on the same places. The particles start
uniform over the whole mosaic.

Each drive runs twice with the same path, noise and filter seed: once with each place's own
photos, once with the photos of another place (a fixed derangement) as the control. The
control keeps everything but the visual evidence, so what it localizes comes from the
geometry alone (for example the mosaic's edges, beyond which no particle survives).

The mosaic is not a real area: neighbouring aerials are unrelated places with seams between
them, and the photos exist only at the places' centres, one aerial side apart.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
from tqdm import tqdm

from rewag_ros.base.config import check_ranges, dump_config, param, replace, to_dict
from rewag_ros.base.errors import DataError
from rewag_ros.base.frames import bearing_deg_to_yaw
from rewag_ros.evaluation.metrics import localized_step
from rewag_ros.io.image_file import read_rgb
from rewag_ros.io.real_pairs import SPLIT, perspective_bearings
from rewag_ros.io.vigor import DatasetInfo, read_split
from rewag_ros.localization.localizer_config import LocalizerConfig
from rewag_ros.model.preprocess import canonical_intrinsics, panorama_crop
from rewag_ros.train.dataset import read_panorama

# the panoramas are resampled to this width before cropping (as `rewag eval-pairs` does)
PANO_WIDTH = 1024
# a local orthographic projection whose x / y are metres east / north of the mosaic's centre
MOSAIC_CRS = '+proj=ortho +lat_0=0 +lon_0=0 +x_0=0 +y_0=0 +ellps=WGS84 +units=m +no_defs'


@dataclass(frozen=True)
class PairTourConfig:
    """The drives of ``rewag eval-tour``."""

    tours: int = param(10, 'drives, each from a random place of the mosaic', (1, 10000))
    stops: int = param(8, 'places per drive, each a neighbour of the one before', (1, 1000))
    look: Literal['around', 'ahead'] = param(
        'around', "the photos at each stop: 'around' turns in place for `headings` of them, "
        "'ahead' takes one along the leg just driven (the first stop: along the next), as "
        'a forward camera would (a perspective-only data set: its one photo)')
    headings: int = param(4, "with look 'around': photos per stop, 360/headings degrees apart "
                          'from north', (1, 36))
    odometry_noise: float = param(0.02, 'relative error (std) of each leg of the odometry',
                                  (0.0, 0.5))
    compass_noise_deg: float = param(3.6, 'std of the compass bearing (degrees)', (0.0, 45.0))
    camera_hfov_deg: float = param(
        90.0, "horizontal field of view of the robot's camera: each photo is cut from the "
        'panorama with it and given to the filter with its intrinsics, which resample it to '
        "the model's view (a perspective-only data set: cut from its one photo, black "
        'beyond it)',
        (60.0, 150.0))
    camera_pitch_deg: float = param(
        0.0, "pitch of the robot's camera, positive down: the photos are cut from the panorama "
        'with the optical axis that far below the horizon and given to the filter as they are '
        '(it takes the camera as level)', (-30.0, 30.0))
    imagery_mpp: float | None = param(
        None, 'pixel size of the map imagery (m): the mosaic is resampled to it before the '
        "database and the field map are built; unset: the pairs' own", (0.05, 1.9))
    places: int = param(0, 'pairs laid out: a seeded choice of this many (0: all of them)',
                        (0, 100000))
    localized_m: float = param(60.0, 'a drive is localized from the first stop after which '
                               'the error stays below this (metres; the default: one tile, '
                               "the paper's criterion)", (0.1, 10000.0))
    seed: int = param(0, 'seed of the mosaic order, the drives, the noise and the filters',
                      (0, 2 ** 31 - 1))
    localizer: LocalizerConfig = field(
        default_factory=LocalizerConfig,
        metadata={'description': 'the filter (its seed and start are set per drive: a '
                                 'seed from seed, uniform over the mosaic)'})

    def __post_init__(self):
        check_ranges(self)


@dataclass
class PairMosaic:
    """The aerials of a pair set on one north-up grid, and what the camera saw at each."""

    image: np.ndarray             # (side, side, 3) uint8, north up
    mpp: float                    # metres per pixel
    aerial_px: int                # side of one aerial (px)
    grid: np.ndarray              # (n, n) place index of each cell, -1 where none
    centres: np.ndarray           # (N, 2) east / north of each place from the mosaic's centre
    panoramas: list[np.ndarray]   # N panoramas (PANO_WIDTH / 2, PANO_WIDTH, 3) uint8
    names: list[str]              # panorama file names
    given_bearing: float | None = None   # a perspective-only set's one photo bearing (deg)

    @property
    def side_m(self) -> float:
        """Side of the square mosaic (m)."""
        return self.image.shape[0] * self.mpp


def pair_mosaic(data_root: str | Path, seed: int = 0, split: str = SPLIT,
                places: int = 0) -> PairMosaic:
    """
    Lay the aerials of the pairs of ``data_root`` (one city) on a square grid (seeded order).

    ``places`` > 0 keeps a seeded choice of that many pairs (for a large set).

    `DataError` naming the reason unless every pair has its own aerial of one size and scale
    with the camera at its centre (what `rewag pairs import` writes).
    """
    root = Path(data_root)
    info = DatasetInfo.read(root)
    cities = sorted(p.parent.name for p in (root / 'splits').glob(f'*/{split}'))
    if len(cities) != 1:
        raise DataError(f'{root}: eval-tour needs one city with a {split}, found {cities or 0}')
    city = cities[0]
    labels = read_split(root / 'splits' / city / split)
    if 0 < places < len(labels):
        keep = np.sort(np.random.default_rng([seed, 3]).choice(len(labels), places, False))
        labels = [labels[i] for i in keep]
    tiles = [lab.sats[0] for lab in labels]
    if len(set(tiles)) != len(tiles) or len(labels) < 2:
        raise DataError(f'{root}/{city}: eval-tour needs at least 2 pairs, each with its own '
                        'aerial (as `rewag pairs import` writes)')
    for lab in labels:
        if np.abs(lab.deltas_px[0]).max() > 0.5:
            raise DataError(f'{root}/{city}: {lab.pano} is not at the centre of its aerial '
                            f'(offset {lab.deltas_px[0].tolist()} px); eval-tour needs the '
                            'camera at the centre, as `rewag pairs import` writes')
    aerials = [read_rgb(root / city / 'satellite' / t, 'aerial') for t in tiles]
    side = aerials[0].shape[0]
    if any(a.shape != (side, side, 3) for a in aerials):
        raise DataError(f'{root}/{city}: eval-tour needs square aerials of one size, got '
                        f'{sorted({a.shape[:2] for a in aerials})}')
    given = perspective_bearings(root).get(city)
    n = math.ceil(math.sqrt(len(labels)))
    order = np.random.default_rng(seed).permutation(len(labels))
    image = np.zeros((n * side, n * side, 3), np.uint8)
    grid = np.full((n, n), -1, np.int64)
    mpp = float(info.mpp[city])
    centres = np.zeros((len(labels), 2))
    for cell, k in enumerate(order):
        r, c = divmod(cell, n)
        image[r * side:(r + 1) * side, c * side:(c + 1) * side] = aerials[k]
        grid[r, c] = k
        centres[k] = ((c + 0.5) * side * mpp - n * side * mpp / 2,
                      n * side * mpp / 2 - (r + 0.5) * side * mpp)
    panos = [cv2.resize(read_panorama(root / city / 'panorama' / lab.pano),
                        (PANO_WIDTH, PANO_WIDTH // 2), interpolation=cv2.INTER_AREA)
             for lab in labels]
    return PairMosaic(image, mpp, side, grid, centres, panos, [lab.pano for lab in labels],
                      None if given is None else float(given))


def write_mosaic_geotiff(mosaic: PairMosaic, path: str | Path,
                         mpp: float | None = None) -> Path:
    """
    Write ``mosaic`` as an RGB GeoTIFF whose map frame is centred on it; returns the path.

    ``mpp``: resample it to about that pixel size first (the extent is kept exactly), as
    coarser satellite imagery of the same places.
    """
    import rasterio
    from rasterio.transform import from_origin
    path = Path(path)
    image, h = mosaic.image, mosaic.side_m / 2
    if mpp is not None and abs(mpp - mosaic.mpp) > 1e-9:
        side = max(1, round(image.shape[0] * mosaic.mpp / mpp))
        image = cv2.resize(image, (side, side), interpolation=cv2.INTER_AREA
                           if mpp > mosaic.mpp else cv2.INTER_LINEAR)
    px = mosaic.side_m / image.shape[0]
    profile = {'driver': 'GTiff', 'width': image.shape[1], 'height': image.shape[0],
               'count': 3, 'dtype': 'uint8', 'crs': MOSAIC_CRS,
               'transform': from_origin(-h, h, px, px), 'photometric': 'RGB'}
    with rasterio.open(path, 'w', **profile) as dst:
        dst.write(np.moveaxis(image, 2, 0))
    return path


def tour_paths(grid: np.ndarray, tours: int, stops: int,
               rng: np.random.Generator) -> list[list[int]]:
    """``tours`` random walks of ``stops`` places over the grid's 4-neighbours (fresh first)."""
    n_r, n_c = grid.shape
    cells = np.argwhere(grid >= 0)
    paths = []
    for _ in range(tours):
        cell = tuple(int(v) for v in cells[rng.integers(len(cells))])
        walk = [cell]
        while len(walk) < stops:
            nbrs = [(cell[0] + a, cell[1] + b) for a, b in ((1, 0), (-1, 0), (0, 1), (0, -1))]
            nbrs = [m for m in nbrs if 0 <= m[0] < n_r and 0 <= m[1] < n_c and grid[m] >= 0]
            fresh = [m for m in nbrs if m not in walk] or nbrs
            cell = fresh[int(rng.integers(len(fresh)))]
            walk.append(cell)
        paths.append([int(grid[c]) for c in walk])
    return paths


def derangement(n: int, rng: np.random.Generator) -> np.ndarray:
    """Return a permutation of ``range(n)`` moving every index (n >= 2): the control's photos."""
    while True:
        perm = rng.permutation(n)
        if not np.any(perm == np.arange(n)):
            return perm


def drive(loc, mosaic: PairMosaic, path: list[int], photos: np.ndarray, cfg: PairTourConfig,
          rng: np.random.Generator, crop_cfg) -> tuple[list[float], list[str]]:
    """
    Run one drive through ``loc`` (started as the caller wishes).

    Returns the error (m) and the lock state (`Estimate.state`) after each stop.
    ``photos (N,)``: the place whose panorama is seen at each place (the identity for the
    real drive).
    """
    camera = replace(crop_cfg, ground_hfov_deg=cfg.camera_hfov_deg)
    K = canonical_intrinsics(camera)
    noise = math.radians(cfg.compass_noise_deg)
    odo, t, errors, states = mosaic.centres[path[0]].copy(), 0.0, [], []
    for i, place in enumerate(path):
        truth = mosaic.centres[place]
        if i:      # turn to the next place, then drive straight: odometry at both ends
            leg = truth - mosaic.centres[path[i - 1]]
            yaw = math.atan2(leg[1], leg[0])
            moved = odo + leg * (1.0 + rng.normal(0.0, cfg.odometry_noise))
            for pos in (odo, moved):
                t += 1.0
                loc.add_odometry(t, float(pos[0]), float(pos[1]), yaw)
                loc.set_heading(t, yaw + rng.normal(0.0, noise))
            odo = moved
        for b in stop_bearings(mosaic, path, i, cfg):      # turn in place, a photo each
            t += 1.0
            yaw = bearing_deg_to_yaw(b)
            loc.add_odometry(t, float(odo[0]), float(odo[1]), yaw)
            loc.set_heading(t, yaw + rng.normal(0.0, noise))
            photo = panorama_crop(mosaic.panoramas[photos[place]], b, camera,
                                  cfg.camera_pitch_deg)
            est = loc.update(photo, K, t)
        errors.append(float(np.linalg.norm(np.asarray(est.mean) - truth)))
        states.append(est.state)
    return errors, states


def stop_bearings(mosaic: PairMosaic, path: list[int], i: int,
                  cfg: PairTourConfig) -> tuple[float, ...]:
    """Compass bearings (deg) of the photos at stop ``i`` of ``path`` (`PairTourConfig.look`)."""
    if mosaic.given_bearing is not None:          # a perspective-only set: its one photo
        return (mosaic.given_bearing,)
    if cfg.look == 'around':
        return tuple(360.0 * k / cfg.headings for k in range(cfg.headings))
    if len(path) == 1:
        return (0.0,)
    a, b = (i - 1, i) if i else (0, 1)             # the leg just driven, or the next one
    east, north = mosaic.centres[path[b]] - mosaic.centres[path[a]]
    return (math.degrees(math.atan2(east, north)) % 360.0,)


def localized_at(errors: list[float], within_m: float) -> int | None:
    """First stop (0-based) from which every error is below ``within_m``; None if never."""
    step = localized_step(errors, within_m)             # `rewag eval`'s definition, 1-based
    return None if step is None else step - 1


def summarize(runs: list[list[float]], cfg: PairTourConfig,
              states: list[list[str]] | None = None) -> dict:
    """
    Count and take medians of the drives' errors ``runs`` (per-stop errors per drive).

    With ``states`` (the lock state after each stop, as ``runs``), also what the filter
    claimed: a stop ``tracking`` within ``localized_m`` of the truth is a right lock, one
    farther away a wrong lock (a confident wrong pose on ``~/pose``).
    """
    at = [localized_at(e, cfg.localized_m) for e in runs]
    done = [a for a in at if a is not None]
    final = np.array([e[-1] for e in runs])
    out = {'localized': len(done), 'drives': len(runs),
           'localized_at_stop': at,
           'median_localized_stop': float(np.median(done)) if done else None,
           'final_within': int(np.sum(final < cfg.localized_m)),
           'median_final_error_m': float(np.median(final)), 'errors_m': runs}
    if states is not None:
        track = [np.array([s == 'tracking' for s in st]) for st in states]
        near = [np.asarray(e) < cfg.localized_m for e in runs]
        wrong = [int(np.sum(t & ~n)) for t, n in zip(track, near)]
        out.update({
            'states': states,
            'wrong_lock_drives': int(sum(w > 0 for w in wrong)),
            'wrong_lock_stops': int(sum(wrong)),
            'right_lock_stops': int(sum(np.sum(t & n) for t, n in zip(track, near))),
            'tracking_at_end': int(sum(bool(t[-1]) for t in track)),
            'right_at_end': int(sum(bool(t[-1] and n[-1]) for t, n in zip(track, near)))})
    return out


def plot_tour(result: dict, path: Path) -> Path:
    """Error after each stop of every drive, real beside control (squares: ``tracking``)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    for ax, key, title in ((axes[0], 'real', "each place's own photos"),
                           (axes[1], 'control', "another place's photos (control)")):
        r = result[key]
        for i, e in enumerate(r['errors_m']):
            x, y = np.arange(1, len(e) + 1), np.maximum(e, 0.1)
            ax.semilogy(x, y, '-o', ms=3, alpha=0.7)
            track = [st == 'tracking' for st in r.get('states', [[]] * (i + 1))[i]]
            if any(track):           # what the filter claimed: a lock ('tracking')
                ax.plot(x[track], y[track], 's', ms=7, mfc='none', mec='k', lw=0)
        ax.axhline(result['config']['localized_m'], color='k', ls='--', lw=1)
        ax.set_title(f'{title}: {r["localized"]} of {r["drives"]} localized, '
                     f'{r.get("wrong_lock_drives", 0)} wrong locks', fontsize=9)
        ax.set_xlabel('stop')
    axes[0].set_ylabel('error of the estimate (m)')
    fig.suptitle(f'{Path(result["weights"]).name} over a mosaic of {result["places"]} '
                 f'aerials of {result["aerial_m"]:.0f} m', fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def evaluate_tour(localizer_for, mosaic: PairMosaic, out: str | Path, cfg: PairTourConfig,
                  crop_cfg, weights: str, progress: bool = True) -> dict:
    """
    Run the drives and their controls; write ``metrics.json``, ``tour.png`` and the config.

    ``localizer_for(cfg)`` builds a fresh `Localizer` from a `LocalizerConfig`: ``cfg.localizer``
    with each drive's own seed and a uniform start; the real drive and its control get the same.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng([cfg.seed, 1])
    paths = tour_paths(mosaic.grid, cfg.tours, cfg.stops, rng)
    control = derangement(len(mosaic.names), rng)
    runs: dict[str, list] = {'real': [], 'control': []}
    states: dict[str, list] = {'real': [], 'control': []}
    for k, path in enumerate(tqdm(paths, desc='drives', unit='drive', disable=not progress)):
        for key, photos in (('real', np.arange(len(mosaic.names))), ('control', control)):
            noise_rng = np.random.default_rng([cfg.seed, 2, k])   # the same for both runs
            loc_cfg = replace(cfg.localizer, seed=cfg.seed * 100003 + k, init_mode='uniform')
            errors, st = drive(localizer_for(loc_cfg), mosaic, path, photos, cfg, noise_rng,
                               crop_cfg)
            runs[key].append(errors)
            states[key].append(st)
    result = {'weights': str(weights), 'places': len(mosaic.names),
              'aerial_m': mosaic.aerial_px * mosaic.mpp, 'mosaic_m': mosaic.side_m,
              'paths': paths, 'config': to_dict(cfg),
              'real': summarize(runs['real'], cfg, states['real']),
              'control': summarize(runs['control'], cfg, states['control'])}
    (out / 'metrics.json').write_text(json.dumps(result, indent=1))
    dump_config(cfg, out / 'eval_tour_config.yaml')
    plot_tour(result, out / 'tour.png')
    return result
