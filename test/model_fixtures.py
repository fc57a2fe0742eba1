"""Model and training test helpers: a tiny VIGOR-layout data set, random poses, cosines."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch

from rewag_ros.io.vigor import (
    DatasetInfo,
    PairLabel,
    offset_m_to_delta_px,
    pano_name,
    satellite_name,
    write_split,
)

CITY = 'Simville'
TILE_M = 60.0


def make_vigor_fixture(root: Path, n: int = 24, seed: int = 0, sat_native: int = 96,
                       mpp: float = 1.25, grid: int = 4) -> dict:
    """
    Write ``n`` panoramas on a ``grid`` of 60 m tiles whose tiles cover 2 x 60 m.

    Returns the true (east, north) offsets in metres of every panorama from its 4 tiles.
    """
    rng = np.random.default_rng(seed)
    (root / CITY / 'panorama').mkdir(parents=True, exist_ok=True)
    (root / CITY / 'satellite').mkdir(parents=True, exist_ok=True)
    names = {}
    for ix in range(grid + 1):
        for iy in range(grid + 1):
            name = satellite_name(60 + iy * 1e-3, 24 + ix * 1e-3)
            names[(ix, iy)] = name
            cv2.imwrite(str(root / CITY / 'satellite' / name),
                        rng.integers(0, 255, (sat_native, sat_native, 3), dtype=np.uint8))
    labels, offsets = [], {}
    for i in range(n):
        x, y = rng.uniform(TILE_M / 2, grid * TILE_M - TILE_M / 2, 2)
        ix, iy = round(x / TILE_M), round(y / TILE_M)
        sx = 1 if x > ix * TILE_M else -1
        sy = 1 if y > iy * TILE_M else -1
        tiles = [(ix, iy), (ix + sx, iy), (ix, iy + sy), (ix + sx, iy + sy)]
        off = np.array([[x - tx * TILE_M, y - ty * TILE_M] for tx, ty in tiles])
        name = pano_name(f'p{i:04d}', 60 + y * 1e-5, 24 + x * 1e-5)
        cv2.imwrite(str(root / CITY / 'panorama' / name),
                    rng.integers(0, 255, (64, 128, 3), dtype=np.uint8))
        labels.append(PairLabel(name, tuple(names[t] for t in tiles),
                                offset_m_to_delta_px(off, mpp)))
        offsets[name] = off
    write_split(root / 'splits' / CITY / 'same_area_balanced_train.txt', labels[:n * 3 // 4])
    write_split(root / 'splits' / CITY / 'same_area_balanced_test.txt', labels[n * 3 // 4:])
    DatasetInfo({CITY: mpp}, {CITY: sat_native}, 'synthetic').write(root)
    return offsets


TRAIN_YAML = """\
model:
  sat_footprint_m: 120.0
batch_size: 6
epochs_triplet: 1
epochs_trinomial: 1
pano_width: 128
max_val_pairs: 6
threads: 1
"""


def random_poses(p: int, seed: int = 0) -> torch.Tensor:
    """``(p, 4)`` network poses: offsets uniform in [-1, 1], headings uniform over the circle."""
    g = torch.Generator().manual_seed(seed)
    yaw = torch.rand(p, generator=g) * 6.283
    return torch.cat([torch.rand(p, 2, generator=g) * 2 - 1,
                      torch.stack([yaw.cos(), yaw.sin()], 1)], 1)


def reference_cosine(model, base: torch.Tensor, poses: torch.Tensor, tiles: torch.Tensor,
                     idx: torch.Tensor) -> torch.Tensor:
    """Cosine ``(P,)`` of the materialised ground embeddings with their tiles' rows ``idx``."""
    t = torch.nn.functional.normalize(tiles.float(), dim=1)[idx]
    with torch.no_grad():
        return (model.ground_head_reference(base, poses) * t).sum(1)
