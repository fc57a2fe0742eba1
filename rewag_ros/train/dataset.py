"""
VIGOR-layout pair loader: real VIGOR and the simulator's pairs through one code path.

`VigorPairs` reads ``ROOT/splits/<City>/<split>`` of one or several roots (VIGOR's split-file
format, parsed by `rewag_ros.io.vigor`), converts every pixel offset to metres with the
city's resolution (`DatasetInfo`: ``rewag_dataset.yaml`` for synthetic data, VIGOR's per-city
m/px at 640 px otherwise), and caches the panoramas (resized to ``pano_width x pano_width/2``)
and the satellite tiles (centre-cropped to the model's ``sat_footprint_m`` and resized to
``sat_px``) in memory as uint8. `VigorPairs.batch` draws the training pairs documented in
`rewag_ros.train.loss`: a 90 deg crop at a random compass heading (the pose heading), its
true pose relative to its positive tile and to one semi-positive tile, and a wrong pose.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from rewag_ros.base.errors import DataError
from rewag_ros.base.frames import bearing_deg_to_yaw
from rewag_ros.io.image_file import read_rgb
from rewag_ros.io.real_pairs import perspective_bearings
from rewag_ros.io.vigor import DatasetInfo, delta_px_to_offset_m, read_split
from rewag_ros.model.config import ModelConfig
from rewag_ros.model.preprocess import panorama_crop, satellite_uint8
from rewag_ros.train.array_cache import cached_array, content_key, file_stamps

WRONG_SHIFT_M = (15.0, 45.0)
WRONG_TURN_DEG = (60.0, 300.0)


def read_panorama(path: Path) -> np.ndarray:
    """Read an equirectangular panorama; `DataError` unless it is 2:1 (never stretched)."""
    img = read_rgb(path)
    if img.shape[1] != 2 * img.shape[0]:
        raise DataError(f'panorama {path} is {img.shape[1]}x{img.shape[0]}, not 2:1 '
                        f'equirectangular; pad it to 2:1 (rewag pairs import does for CVUSA)')
    return img


def pose_vector(offset_en_m: np.ndarray, yaw: np.ndarray, tile_size_m: float) -> np.ndarray:
    """Offsets ``(N, 2)`` east/north m + ENU yaws ``(N,)`` -> network poses ``(N, 4)``."""
    off = np.asarray(offset_en_m, dtype=np.float64).reshape(-1, 2) / (tile_size_m / 2.0)
    yaw = np.asarray(yaw, dtype=np.float64).reshape(-1)
    return np.concatenate([off, np.cos(yaw)[:, None], np.sin(yaw)[:, None]],
                          axis=1).astype(np.float32)


def images_to_tensor(images: np.ndarray, cfg: ModelConfig) -> torch.Tensor:
    """(B, H, W, 3) uint8 -> (B, 3, H, W) float32 normalised like `preprocess.normalise`."""
    # WRITEABLE: a slice of a read-only cache map is copied, not handed to torch as is
    x = np.require(images, np.uint8, ['C_CONTIGUOUS', 'WRITEABLE'])
    x = torch.from_numpy(x).permute(0, 3, 1, 2).float().div_(255.0)
    mean = torch.tensor(cfg.mean).view(1, 3, 1, 1)
    std = torch.tensor(cfg.std).view(1, 3, 1, 1)
    return (x - mean) / std


def _city_tiles(root: Path, city: str) -> list[str]:
    """Tile names of a city: ``splits/<City>/satellite_list.txt`` or the satellite folder."""
    listing = root / 'splits' / city / 'satellite_list.txt'
    if listing.is_file():
        return [ln.strip() for ln in listing.read_text().splitlines() if ln.strip()]
    return sorted(p.name for p in (root / city / 'satellite').iterdir()
                  if p.suffix.lower() in ('.png', '.jpg'))


@dataclass
class PairBatch:
    """One training/eval batch; all tensors share the batch dimension B."""

    ground: torch.Tensor        # (B, 3, h, w)
    sat_pos: torch.Tensor       # (B, 3, s, s)
    sat_semi: torch.Tensor      # (B, 3, s, s)
    pose_pos: torch.Tensor      # (B, 4) true pose relative to the positive tile
    pose_semi: torch.Tensor     # (B, 4) true pose relative to the semi-positive tile
    pose_wrong: torch.Tensor    # (B, 4) wrong pose relative to the positive tile
    tile_pos: torch.Tensor      # (B,) tile ids
    tile_semi: torch.Tensor     # (B,)
    containing: torch.Tensor    # (B, 4) ids of the 4 tiles containing each panorama


class VigorPairs:
    """Panorama/satellite pairs of one split of a VIGOR-layout data set, cached in memory."""

    def __init__(self, root: str | Path | list, split: str, cfg: ModelConfig,
                 cities: tuple[str, ...] = (), pano_width: int = 512, max_pairs: int = 0,
                 progress: bool = True, all_tiles: bool = False,
                 cache_dir: str | Path | None = None):
        roots = [Path(r) for r in (root if isinstance(root, (list, tuple)) else [root])]
        self.roots, self.cfg = roots, cfg
        # A "source" is one city of one root: (root, city, metres per pixel, footprint m).
        sources: list[tuple[Path, str, float, float]] = []
        for r in roots:
            if not (r / 'splits').is_dir():
                raise DataError(f'{r} is not a VIGOR-layout data set (no splits/ folder)')
            info = DatasetInfo.read(r)
            found = sorted(p.parent.name for p in (r / 'splits').glob(f'*/{split}'))
            for city in found:
                if cities and city not in cities:
                    continue
                if city not in info.mpp:
                    raise DataError(f'city {city} has no resolution in {r}; known: '
                                    f'{sorted(info.mpp)}')
                sources.append((r, city, info.mpp[city], info.footprint_m(city)))
        if not sources:
            raise DataError(f'no split file {split!r} under <root>/splits/<City>/ of '
                            f'{[str(r) for r in roots]} (cities requested: '
                            f'{list(cities) or "all"})')
        for r, city, _, fp in sources:
            if fp < cfg.sat_footprint_m * 0.98:
                raise DataError(f'{r}/{city}: satellite tiles cover {fp:.1f} m but the model '
                                f'needs sat_footprint_m={cfg.sat_footprint_m}; lower it')
        labels, src_of = [], []
        for si, (r, city, _, _) in enumerate(sources):
            for lab in read_split(r / 'splits' / city / split):
                labels.append(lab)
                src_of.append(si)
        if max_pairs and len(labels) > max_pairs:
            keep = np.sort(np.random.default_rng(0).choice(len(labels), max_pairs, False))
            labels = [labels[i] for i in keep]
            src_of = [src_of[i] for i in keep]
        self.sources, self.labels = sources, labels
        self.cities = [sources[si][1] for si in src_of]
        tile_index: dict[tuple[int, str], int] = {}
        ids = np.zeros((len(labels), 4), dtype=np.int64)
        offsets = np.zeros((len(labels), 4, 2))
        for i, (lab, si) in enumerate(zip(labels, src_of)):
            for k, sat in enumerate(lab.sats):
                ids[i, k] = tile_index.setdefault((si, sat), len(tile_index))
            offsets[i] = delta_px_to_offset_m(lab.deltas_px, sources[si][2])
        if all_tiles:                # gallery = every tile of the city, not only those used
            for si, (r, city, _, _) in enumerate(sources):
                for name in _city_tiles(r, city):
                    tile_index.setdefault((si, name), len(tile_index))
        self.tile_ids, self.offsets_m = ids, offsets
        # Bearing of the one view of a perspective-only panorama (Dayton), else NaN.
        persp = [perspective_bearings(r) for r, _, _, _ in sources]
        self.given_bearing = np.array([persp[si].get(sources[si][1], np.nan) for si in src_of])
        self.tile_keys = list(tile_index)
        self.footprints = {city: fp for _, city, _, fp in sources}
        pano_files = [sources[si][0] / sources[si][1] / 'panorama' / lab.pano
                      for lab, si in zip(labels, src_of)]

        def fill_panos(out: np.ndarray) -> None:
            for i in tqdm(range(len(pano_files)), desc=f'panoramas ({split})',
                          disable=not progress, mininterval=5):
                out[i] = cv2.resize(read_panorama(pano_files[i]), (pano_width, pano_width // 2),
                                    interpolation=cv2.INTER_AREA)

        def fill_sats(out: np.ndarray) -> None:
            for t in tqdm(range(len(self.tile_keys)), desc=f'tiles ({split})',
                          disable=not progress, mininterval=5):
                si, name = self.tile_keys[t]
                r, city, _, fp = sources[si]
                out[t] = self._sat(read_rgb(r / city / 'satellite' / name), fp)

        # (M, W/2, W, 3) and (T, S, S, 3) uint8; with cache_dir, one mapped copy per machine.
        key = None if cache_dir is None else content_key(file_stamps(pano_files), pano_width)
        self.panos = cached_array(cache_dir, 'panos', key,
                                  (len(labels), pano_width // 2, pano_width, 3), fill_panos)
        sat_files = [sources[si][0] / sources[si][1] / 'satellite' / name
                     for si, name in self.tile_keys]
        sat_key = None if cache_dir is None else content_key(
            file_stamps(sat_files), [sources[si][3] for si, _ in self.tile_keys],
            cfg.sat_px, cfg.sat_footprint_m)
        self.sats = cached_array(cache_dir, 'sats', sat_key,
                                 (len(self.tile_keys), cfg.sat_px, cfg.sat_px, 3), fill_sats)

    def _sat(self, img: np.ndarray, footprint_m: float) -> np.ndarray:
        """Centre-crop a tile to the model's footprint, then resize to ``sat_px``."""
        side = img.shape[0]
        keep = round(side * self.cfg.sat_footprint_m / footprint_m)
        if keep < side:
            o = (side - keep) // 2
            img = img[o:o + keep, o:o + keep]
        return satellite_uint8(np.ascontiguousarray(img), self.cfg)

    def __len__(self) -> int:
        """Return the number of panoramas."""
        return len(self.labels)

    def batch(self, idx: np.ndarray, rng: np.random.Generator, augment: bool = False,
              semi_choice: np.ndarray | None = None,
              bearings: np.ndarray | None = None) -> PairBatch:
        """
        Draw the pairs of panoramas ``idx (B,)`` (headings, semi tiles, wrong poses).

        ``bearings (B,)`` compass degrees of the crops (default: uniform random); a
        perspective-only panorama always uses its given bearing.
        """
        idx = np.asarray(idx, dtype=np.int64)
        b = len(idx)
        drawn = rng.uniform(0.0, 360.0, b)
        bearings = drawn if bearings is None else np.asarray(bearings, dtype=float)
        given = self.given_bearing[idx]
        bearings = np.where(np.isnan(given), bearings, given)
        yaw = bearing_deg_to_yaw(bearings)
        crops = np.stack([panorama_crop(self.panos[i], bearings[j], self.cfg)
                          for j, i in enumerate(idx)])
        poses = self.poses(idx, yaw, rng, semi_choice)
        ground = images_to_tensor(crops, self.cfg)
        if augment:
            gain = torch.from_numpy(rng.uniform(0.8, 1.2, (b, 1, 1, 1))).float()
            bias = torch.from_numpy(rng.uniform(-0.2, 0.2, (b, 3, 1, 1))).float()
            ground = ground * gain + bias
        ids, semi_ids = poses['ids'], poses['semi_ids']
        return PairBatch(
            ground=ground,
            sat_pos=images_to_tensor(self.sats[ids[:, 0]], self.cfg),
            sat_semi=images_to_tensor(self.sats[semi_ids], self.cfg),
            pose_pos=torch.from_numpy(poses['pos']), pose_semi=torch.from_numpy(poses['semi']),
            pose_wrong=torch.from_numpy(poses['wrong']),
            tile_pos=torch.from_numpy(ids[:, 0]), tile_semi=torch.from_numpy(semi_ids),
            containing=torch.from_numpy(ids))

    def poses(self, idx: np.ndarray, yaw: np.ndarray, rng: np.random.Generator,
              semi_choice: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """
        Poses of panoramas ``idx (B,)`` seen with ENU ``yaw (B,)``: ``pos``, ``semi``, ``wrong``.

        Each ``(B, 4)``; ``ids (B, 4)`` the containing tiles, ``semi_ids (B,)`` the drawn one.
        """
        b = len(idx)
        semi = rng.integers(1, 4, b) if semi_choice is None else semi_choice
        off = self.offsets_m[idx]                                        # (B, 4, 2)
        ts = self.cfg.tile_size_m
        mode = rng.integers(0, 3, b)                      # 0 offset, 1 heading, 2 both
        ang = rng.uniform(0.0, 2 * math.pi, b)
        mag = rng.uniform(*WRONG_SHIFT_M, b) * (mode != 1)
        shift = np.stack([np.cos(ang), np.sin(ang)], 1) * mag[:, None]
        turn = np.radians(rng.uniform(*WRONG_TURN_DEG, b)) * (mode != 0)
        ids = self.tile_ids[idx]
        return {'pos': pose_vector(off[:, 0], yaw, ts),
                'semi': pose_vector(off[np.arange(b), semi], yaw, ts),
                'wrong': pose_vector(off[:, 0] + shift, yaw + turn, ts),
                'ids': ids, 'semi_ids': ids[np.arange(b), semi]}
