"""
`rewag eval-pairs --matcher warp-field`: a trained warp field on a VIGOR-layout split.

The protocol, queries and metric names of `rewag_ros.evaluation.view_warp_pairs` (the same
crops, poses and 30 m pose test); only the descriptors change: the ground crop's is the
teacher's projected column features (`WarpField.ground_descriptors`), an aerial's at a pose is
the field sampled along that pose's rays, with the aerial's frozen features computed once per
tile (gray, or colour with the field's ``color``, resampled to its ``aerial_mpp``).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from rewag_ros.evaluation.view_warp_pairs import SPLIT, evaluate
from rewag_ros.model.view_warp import aerial_view
from rewag_ros.model.warp_field import WarpField, field_image, load_field


class _FieldMatcher:
    """The ground side: ``cfg`` (the field's view) and ``descriptor(crop)``."""

    def __init__(self, field: WarpField):
        self.field, self.cfg = field, field.cfg.view

    def descriptor(self, crop: np.ndarray) -> np.ndarray:
        return self.field.ground_descriptors(np.asarray(crop)[None])[0]


class _FieldGallery:
    """The aerial side: frozen features once per tile, the field sampled per pose."""

    def __init__(self, matcher: _FieldMatcher, tiles: list[np.ndarray], mpp: list[float]):
        self.field, self.tiles, self.mpp = matcher.field, tiles, mpp
        self._taps: dict[int, tuple] = {}

    def view(self, t: int, east: float, north: float, bearing_deg: float) -> np.ndarray:
        return aerial_view(self.tiles[t], self.mpp[t], self.field.cfg.view, east, north,
                           math.radians(bearing_deg))

    def descriptors(self, tiles, east: float, north: float, bearing_deg: float) -> np.ndarray:
        """``(len(tiles), columns * dims)`` L2-normalised descriptors at one pose."""
        out = []
        pose = [torch.tensor([v], dtype=torch.float32)
                for v in (east, north, math.radians(bearing_deg))]
        for t in (int(t) for t in tiles):
            if t not in self._taps:
                cfg = self.field.cfg
                img = field_image(self.tiles[t], self.mpp[t], cfg.aerial_mpp, cfg.color)
                taps, padded = self.field.frozen(img)
                with torch.no_grad():
                    self._taps[t] = (self.field.encode(taps), padded, img.shape[0])
            taps, padded, side = self._taps[t]
            with torch.no_grad():
                d = self.field.columns(taps, padded, side, *pose).flatten()
            out.append((d / d.norm().clamp_min(1e-9)).numpy())
        return np.stack(out)


def evaluate_field(weights: str | Path, data_root, out, split: str = SPLIT, seed: int = 0,
                   max_queries: int = 0, headings=None, field: WarpField | None = None,
                   progress: bool = True) -> Path:
    """Evaluate the warp field at ``weights``; write metrics.json + plots, return its path."""
    if field is None:
        field = load_field(weights)
    matcher = _FieldMatcher(field)
    return evaluate(data_root, out, field.cfg.view, split=split, seed=seed,
                    max_queries=max_queries, headings=headings, matcher=matcher,
                    progress=progress, gallery_factory=_FieldGallery, name='warp-field',
                    extra={'weights': str(weights)})
