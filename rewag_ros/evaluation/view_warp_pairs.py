"""
`rewag eval-pairs --matcher view-warp`: the zero-shot view-warp matcher on a VIGOR-layout split.

Same protocol and metric names as `rewag_ros.train.evaluation` (``rewag eval-pairs`` with a
weights file): every panorama of the split is a query, cropped with the repository's own
`panorama_crop` at each of ``headings`` (a perspective-only panorama, e.g. Dayton: at its given
bearing; without headings one seeded random bearing); the gallery is every aerial tile of the
split's cities, each warped into the query's view at the query's pose (offset relative to its
positive tile, same heading) by `rewag_ros.model.view_warp.aerial_view`. ``pose_acc``: the true
pose beats the pose shifted 30 m in a random direction (same heading) on the positive tile;
``pose_acc_other_tile`` is the same test on a random other tile. ``median_rank`` counts the
gallery tiles scoring above the positive (0 = ranked first), as ``eval-pairs`` does.

A pose-masked gallery (one with a ``reference`` attribute: the point its masks read from, the
query's tile centre in the aerial's frame) reads from ``(0, 0)``. With ``tile_offset_m`` R the
query's tile centre is moved instead: the camera's offset from it is drawn uniformly from the
square ``[-R, R]^2`` (seeded), as a particle lies anywhere in its tile; the aerial, and so the
true pose's reading, is unchanged.

Aerial tiles are used at their native resolution; ``mpp`` comes from ``rewag_dataset.yaml``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
from tqdm import tqdm

from rewag_ros.base.config import to_dict
from rewag_ros.base.errors import ConfigError
from rewag_ros.io.image_file import read_rgb, write_rgb
from rewag_ros.io.vigor import DatasetInfo
from rewag_ros.model.preprocess import panorama_crop
from rewag_ros.model.view_warp import ViewWarpConfig, ViewWarpMatcher, aerial_view
from rewag_ros.train.dataset import VigorPairs
from rewag_ros.train.evaluation import (
    POSE_TEST_SHIFT_M,
    query_list,
    similarity_histogram,
)

SPLIT = 'same_area_balanced_test.txt'
# 2 pi f for the default 256 px / 90 deg view is ~804 px: 1024 keeps the crop's resolution
PANO_WIDTH = 1024


def _tie_score(diff: np.ndarray) -> np.ndarray:
    """1 where ``diff`` > 0, 1/2 for a tie (a pose-blind matcher scores 0.5)."""
    return (diff > 1e-6) + 0.5 * (np.abs(diff) <= 1e-6)


class WarpedGallery:
    """Warped-aerial descriptors, computed once per (tile, pose) and cached."""

    def __init__(self, matcher: ViewWarpMatcher, tiles: list[np.ndarray], mpp: list[float]):
        self.matcher, self.tiles, self.mpp = matcher, tiles, mpp
        self._cache: dict[tuple, np.ndarray] = {}

    def view(self, t: int, east: float, north: float, bearing_deg: float) -> np.ndarray:
        return aerial_view(self.tiles[t], self.mpp[t], self.matcher.cfg, east, north,
                           math.radians(bearing_deg))

    def descriptors(self, tiles, east: float, north: float, bearing_deg: float) -> np.ndarray:
        """``(len(tiles), D)`` descriptors of ``tiles`` warped at one pose."""
        keys = [(int(t), round(east, 3), round(north, 3), round(bearing_deg, 3)) for t in tiles]
        todo = [k for k in dict.fromkeys(keys) if k not in self._cache]
        for s in range(0, len(todo), 16):
            chunk = todo[s:s + 16]
            views = np.stack([self.view(k[0], east, north, bearing_deg) for k in chunk])
            for k, d in zip(chunk, self.matcher.descriptors(views)):
                self._cache[k] = d
        return np.stack([self._cache[k] for k in keys])


def _scorer(gallery, crop: np.ndarray, g: np.ndarray):
    """Return the gallery's own ``scorer`` for this query, else dot products with ``g``."""
    if hasattr(gallery, 'scorer'):
        return gallery.scorer(crop, g)

    def dot(tiles, east: float, north: float, bearing_deg: float) -> np.ndarray:
        return gallery.descriptors(tiles, east, north, bearing_deg) @ g
    return dot


def _contact_sheet(rows: list[tuple[np.ndarray, np.ndarray]], path: Path) -> Path:
    """Write query crops (left) next to their warped true aerials (right), one pair a row."""
    sheet = np.concatenate([np.concatenate([g, a], 1) for g, a in rows], 0)
    return write_rgb(path, sheet, 'contact sheet')


def evaluate(data_root, out, cfg: ViewWarpConfig | None = None, split: str = SPLIT,
             seed: int = 0, max_queries: int = 0, headings=None,
             matcher: ViewWarpMatcher | None = None, progress: bool = True,
             gallery_factory=None, name: str = 'view-warp', extra: dict | None = None,
             tile_offset_m: float = 0.0) -> Path:
    """
    Run the protocol of the module docstring; write metrics.json + plots, return its path.

    ``matcher`` gives ``cfg`` and ``descriptor(crop)``; ``gallery_factory(matcher, tiles, mpp)``
    (default: the view-warp gallery) gives ``descriptors(tiles, east, north, bearing_deg)`` and
    ``view(...)`` for the contact sheet. A gallery with a ``scorer(crop, g)`` method scores
    through the function it returns, ``(tiles, east, north, bearing_deg) -> (len(tiles),)``
    (a cascade), instead of descriptor dot products. ``name`` and ``extra`` go into
    metrics.json. ``tile_offset_m``: the module docstring (a masked gallery only).
    """
    cfg = cfg or ViewWarpConfig()
    if not 0.0 <= tile_offset_m <= 60.0:
        raise ConfigError(f'tile_offset_m must be in [0, 60] m, got {tile_offset_m}')
    roots = [Path(r) for r in (data_root if isinstance(data_root, (list, tuple))
                               else [data_root])]
    infos = [DatasetInfo.read(r) for r in roots]
    smallest = min(i.footprint_m(c) for i in infos for c in i.mpp)
    # the pair reader resizes tiles for a network; tiny ones suffice as the warp reads the files
    crop_cfg = cfg.crop_config(sat_px=32, sat_footprint_m=smallest,
                               tile_size_m=min(60.0, smallest))
    data = VigorPairs(roots, split, crop_cfg, pano_width=PANO_WIDTH, progress=progress,
                      all_tiles=True)
    tiles, mpp = [], []
    for si, tile_name in data.tile_keys:
        root, city, city_mpp, _ = data.sources[si]
        tiles.append(read_rgb(root / city / 'satellite' / tile_name))
        mpp.append(city_mpp)
    matcher = matcher or ViewWarpMatcher(cfg)
    gallery = (gallery_factory or WarpedGallery)(matcher, tiles, mpp)
    masked = hasattr(gallery, 'reference')
    if tile_offset_m and not masked:
        raise ConfigError(f'tile_offset_m moves the tile centre that a pose mask reads from; '
                          f'the {name} gallery has no pose mask')
    n_pano = len(data) if not max_queries else min(max_queries, len(data))
    qpano, qbear = query_list(data, n_pano, headings)
    rng = np.random.default_rng(seed)
    other_rng = np.random.default_rng([seed, 1])
    offset_rng = np.random.default_rng([seed, 2])
    if qbear is None:
        given = data.given_bearing[qpano]
        qbear = np.where(np.isnan(given), rng.uniform(0.0, 360.0, len(qpano)), given)
    t = len(tiles)
    everything = np.arange(t)
    ranks, hits, pose_ok, prior_ok, pos_s, semi_s, neg_s, sheet = ([] for _ in range(8))
    for q in tqdm(range(len(qpano)), desc=f'{name} queries', disable=not progress,
                  mininterval=5):
        i, bearing = int(qpano[q]), float(qbear[q])
        crop = panorama_crop(data.panos[i], bearing, crop_cfg)
        g = matcher.descriptor(crop)
        score = _scorer(gallery, crop, g)
        east, north = (float(v) for v in data.offsets_m[i, 0])
        if masked:           # the tile centre, (0, 0) unless moved (module docstring)
            gallery.reference = (0.0, 0.0)
            if tile_offset_m:
                d = offset_rng.uniform(-tile_offset_m, tile_offset_m, 2)
                gallery.reference = (east - float(d[0]), north - float(d[1]))
        containing = data.tile_ids[i]
        pos_t = int(containing[0])
        sim = score(everything, east, north, bearing)                                 # (T,)
        ranks.append(int((sim > sim[pos_t]).sum()))
        hits.append(bool(np.isin(int(sim.argmax()), containing)))
        pos_s.append(sim[pos_t])
        semi_s += list(sim[containing[1:]])
        neg = sim[~np.isin(everything, containing)]
        if len(neg):
            neg_s += list(neg[rng.choice(len(neg), min(len(neg), 50), replace=False)])
        ang = rng.uniform(0.0, 2 * math.pi)
        we = east + POSE_TEST_SHIFT_M * math.cos(ang)
        wn = north + POSE_TEST_SHIFT_M * math.sin(ang)
        # both poses of the pose test scored alike, as one-tile lists
        pose_ok.append(_tie_score(score([pos_t], east, north, bearing)[0]
                                  - score([pos_t], we, wn, bearing)[0]))
        if t > 1:                # the same test on another tile: a pose prior passes it
            other = (pos_t + int(other_rng.integers(1, t))) % t
            prior_ok.append(_tie_score(score([other], east, north, bearing)[0]
                                       - score([other], we, wn, bearing)[0]))
        if len(sheet) < 4 and (not sheet or i != sheet[-1][0]):
            sheet.append((i, crop, gallery.view(pos_t, east, north, bearing)))
    rank = np.array(ranks)
    k1 = max(1, round(t * 0.01))
    metrics = {
        'matcher': name,
        'queries': len(rank), 'gallery': int(t), 'tiles': int(t), 'panoramas': int(n_pano),
        'headings': [float(h) for h in headings] if headings else 'random',
        'r@1': float(np.mean(rank < 1)), 'r@5': float(np.mean(rank < 5)),
        'r@1%': float(np.mean(rank < k1)), 'hit_rate': float(np.mean(hits)),
        'pose_acc': float(np.mean(pose_ok)),
        'pose_acc_other_tile': float(np.mean(prior_ok)) if prior_ok else 0.5,
        'median_rank': float(np.median(rank)), 'tile_offset_m': float(tile_offset_m),
    }
    sims = {'positive': np.array(pos_s), 'semi_positive': np.array(semi_s),
            'negative': np.array(neg_s)}
    metrics.update({f'mean_sim_{k}': float(v.mean()) if len(v) else float('nan')
                    for k, v in sims.items()})
    metrics.update({'data': [str(r) for r in roots], 'split': split, 'seed': seed,
                    'mpp': {c: m for i in infos for c, m in i.mpp.items()},
                    'view_warp_config': to_dict(cfg), **(extra or {})})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    similarity_histogram(sims, out / 'similarity_histogram.png',
                         f'{name} h={cfg.camera_height_m:g} m: R@1 {metrics["r@1"]:.3f} '
                         f'R@5 {metrics["r@5"]:.3f} pose_acc {metrics["pose_acc"]:.3f}')
    _contact_sheet([(c, a) for _, c, a in sheet], out / 'contact_sheet.png')
    path = out / 'metrics.json'
    path.write_text(json.dumps(metrics, indent=2))
    return path
