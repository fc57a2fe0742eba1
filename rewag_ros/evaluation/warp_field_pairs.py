"""
`rewag eval-pairs --matcher warp-field`: a trained warp field on a VIGOR-layout split.

The protocol, queries and metric names of `rewag_ros.evaluation.view_warp_pairs` (the same
crops, poses and 30 m pose test); only the descriptors change: the ground crop's is the
teacher's projected column features (`WarpField.ground_descriptors`), an aerial's at a pose is
the field sampled along that pose's rays, with the aerial's frozen features computed once per
tile (gray, or colour with the field's ``color``, resampled to its ``aerial_mpp``).

`evaluate_field_teacher` (``--matcher warp-field-teacher``) is the field's teacher in the
field's own space: the view-warp matcher on aerials as the field reads them (gray unless
``color``), both descriptors projected on the field's ``projection``. It is what a field that
matched its teacher exactly would score, so the gap to it is the student's and the gap from it
to the full view-warp matcher is the projection's.

`evaluate_field_table` (``--matcher warp-field-table``) scores the same field the way the
filter can afford, through a `rewag_ros.model.field_table.FieldTable` per aerial (the MLP per
cell, a few points per view column read through precomputed ray patterns, a tabulated norm).
With ``rerank`` K it is the filter's cascade (`rewag_ros.localization.mode_check`): the
table's K best aerials of a query are re-ordered by the field's teacher, the view-warp matcher
on the field's backbone, on each aerial as a field map stores it (RGB at the field's
``aerial_mpp``), ahead of the rest; the pose test's two poses are the teacher's too (one-tile
lists: K >= 1 takes the tile). A pose mask (`VARIANTS`) masks the teacher as it masks the
table.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from rewag_ros.base.config import to_dict
from rewag_ros.base.errors import ConfigError
from rewag_ros.evaluation.view_warp_pairs import SPLIT, WarpedGallery, evaluate
from rewag_ros.model.field_table import FieldTable, FieldTableConfig
from rewag_ros.model.view_warp import ViewWarpMatcher, aerial_view
from rewag_ros.model.warp_field import WarpField, field_image, load_field

# pose masks of the tabulated field, as the network's variants: 'rewag' scores each pose,
# 'heading_only' reads the aerial from the query's tile centre (the gallery's `reference`) at
# the pose's heading, 'wag' averages the descriptors of 8 headings there (no pose at all)
VARIANTS = ('rewag', 'heading_only', 'wag')


class _FieldMatcher:
    """The ground side: ``cfg`` (the field's view) and ``descriptor(crop)``."""

    def __init__(self, field: WarpField):
        self.field, self.cfg = field, field.cfg.view

    def descriptor(self, crop: np.ndarray) -> np.ndarray:
        return self.field.ground_descriptors(np.asarray(crop)[None])[0]

    def descriptors(self, views: np.ndarray) -> np.ndarray:
        """Projected teacher descriptors of camera views (or warped aerials): ``(N, C * D)``."""
        return self.field.ground_descriptors(np.asarray(views))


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


class _TableGallery(_FieldGallery):
    """The aerial side through a `FieldTable` per tile (built on first use), pose-masked."""

    def __init__(self, matcher: _FieldMatcher, tiles: list[np.ndarray], mpp: list[float],
                 table_cfg: FieldTableConfig, variant: str = 'rewag'):
        super().__init__(matcher, tiles, mpp)
        if variant not in VARIANTS:
            raise ConfigError(f'variant {variant!r} unknown; valid: {list(VARIANTS)}')
        self.table_cfg, self.variant = table_cfg, variant
        # the query's tile centre in the aerial's frame, set per query by `evaluate`
        self.reference = (0.0, 0.0)
        self._tables: dict[int, FieldTable] = {}

    def descriptors(self, tiles, east: float, north: float, bearing_deg: float) -> np.ndarray:
        """``(len(tiles), columns * dims)`` table descriptors at one pose (`VARIANTS`)."""
        cfg = self.field.cfg
        if self.variant == 'rewag':
            poses = np.array([[east, north, math.radians(bearing_deg)]], np.float32)
        elif self.variant == 'heading_only':                # the position masked
            poses = np.array([[*self.reference, math.radians(bearing_deg)]], np.float32)
        else:                                               # no pose: 8 headings averaged
            poses = np.c_[np.tile(self.reference, (8, 1)),
                          np.arange(8) * math.pi / 4].astype(np.float32)
        out = []
        for t in (int(t) for t in tiles):
            if t not in self._tables:
                img = field_image(self.tiles[t], self.mpp[t], cfg.aerial_mpp, cfg.color)
                self._tables[t] = FieldTable(self.field, img, self.table_cfg)
            d = self._tables[t].descriptors(poses)
            if len(d) > 1:       # 'wag': the mean of 8 descriptors, back to unit length
                d = d.mean(0)
                d = d / max(float(np.linalg.norm(d)), 1e-12)
            # one pose: over the table's grid norm, exactly as the filter scores it
            out.append(d.reshape(-1))
        return np.stack(out)

    def scorer(self, crop: np.ndarray, g: np.ndarray):
        """Scores as the filter's: the frame on each table's basis (`basis_dims`), if any."""
        return lambda tiles, east, north, bearing_deg: self.table_scores(
            tiles, east, north, bearing_deg, g)

    def table_scores(self, tiles, east: float, north: float, bearing_deg: float,
                     g: np.ndarray) -> np.ndarray:
        """Scores ``(len(tiles),)`` of the ground descriptor ``g`` ``(C * D,)`` at one pose."""
        d = self.descriptors(tiles, east, north, bearing_deg)           # builds the tables
        if not self.table_cfg.basis_dims:
            return d @ g
        cols, out = g.reshape(self.field.cfg.columns, -1), np.empty(len(d), np.float32)
        for i, t in enumerate(int(t) for t in tiles):
            on = (cols @ self._tables[t].basis.numpy()).reshape(-1)
            out[i] = d[i] @ on / max(float(np.linalg.norm(on)), 1e-12)
        return out


class _CascadeGallery(_TableGallery):
    """`_TableGallery` whose ``scorer`` re-ranks the table's ``rerank`` best by the teacher."""

    def __init__(self, matcher: _FieldMatcher, tiles: list[np.ndarray], mpp: list[float],
                 table_cfg: FieldTableConfig, rerank: int, variant: str = 'rewag'):
        super().__init__(matcher, tiles, mpp, table_cfg, variant)
        cfg = self.field.cfg
        self.rerank = rerank
        self.teacher = ViewWarpMatcher(cfg.view, backbone=self.field.backbone)
        stored = [field_image(t, m, cfg.aerial_mpp, True) for t, m in zip(tiles, mpp)]
        self.warped = WarpedGallery(self.teacher, stored, [cfg.aerial_mpp] * len(tiles))

    def scorer(self, crop: np.ndarray, g: np.ndarray):
        """Scores ``(len(tiles),)``: the re-ranked ones above the rest, in the teacher's order."""
        gt = self.teacher.descriptor(crop)

        def score(tiles, east: float, north: float, bearing_deg: float) -> np.ndarray:
            tiles = np.asarray(tiles)
            s = self.table_scores(tiles, east, north, bearing_deg, g)
            top = np.argsort(-s, kind='stable')[:self.rerank]
            # cosines are <= 1: 2 + a cosine ranks every re-ranked tile above the others
            s[top] = 2.0 + self._teacher(tiles[top], east, north, bearing_deg) @ gt
            return s
        return score

    def _teacher(self, tiles, east: float, north: float, bearing_deg: float) -> np.ndarray:
        """Return the teacher's descriptors ``(len(tiles), D)`` under the table's pose mask."""
        if self.variant == 'rewag':
            return self.warped.descriptors(tiles, east, north, bearing_deg)
        if self.variant == 'heading_only':                 # read from the tile centre
            return self.warped.descriptors(tiles, *self.reference, bearing_deg)
        d = np.mean([self.warped.descriptors(tiles, *self.reference, 45.0 * k)
                     for k in range(8)], 0)
        return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)


def _read_each_pose(field: WarpField, weights) -> None:
    """Refuse an ablation field where the matcher reads every pose as it comes."""
    if field.variant != 'rewag':
        raise ConfigError(f'{weights}: a {field.variant!r} field reads the tile centre; '
                          f'evaluate it with --matcher warp-field-table (its pose mask)')


def evaluate_field(weights: str | Path, data_root, out, split: str = SPLIT, seed: int = 0,
                   max_queries: int = 0, headings=None, field: WarpField | None = None,
                   progress: bool = True) -> Path:
    """Evaluate the warp field at ``weights``; write metrics.json + plots, return its path."""
    if field is None:
        field = load_field(weights)
    _read_each_pose(field, weights)
    matcher = _FieldMatcher(field)
    return evaluate(data_root, out, field.cfg.view, split=split, seed=seed,
                    max_queries=max_queries, headings=headings, matcher=matcher,
                    progress=progress, gallery_factory=_FieldGallery, name='warp-field',
                    extra={'weights': str(weights)})


def evaluate_field_teacher(weights: str | Path, data_root, out, split: str = SPLIT,
                           seed: int = 0, max_queries: int = 0, headings=None,
                           field: WarpField | None = None, progress: bool = True) -> Path:
    """Evaluate the projected teacher of the field at ``weights`` (module docstring)."""
    import cv2
    if field is None:
        field = load_field(weights)
    _read_each_pose(field, weights)
    color = field.cfg.color

    def gallery(matcher, tiles, mpp):
        if not color:        # as the teacher saw the field's gray training imagery
            tiles = [np.repeat(cv2.cvtColor(t, cv2.COLOR_RGB2GRAY)[..., None], 3, axis=2)
                     for t in tiles]
        return WarpedGallery(matcher, tiles, mpp)

    return evaluate(data_root, out, field.cfg.view, split=split, seed=seed,
                    max_queries=max_queries, headings=headings, matcher=_FieldMatcher(field),
                    progress=progress, gallery_factory=gallery, name='warp-field-teacher',
                    extra={'weights': str(weights)})


def evaluate_field_table(weights: str | Path, data_root, out, split: str = SPLIT,
                         seed: int = 0, max_queries: int = 0, headings=None,
                         table: FieldTableConfig | None = None,
                         field: WarpField | None = None, progress: bool = True,
                         rerank: int = 0, variant: str | None = None,
                         tile_offset_m: float = 0.0) -> Path:
    """
    Evaluate the field at ``weights`` through a `FieldTable` per tile (+ ``rerank``).

    ``variant``: a pose mask of `VARIANTS` (default: the one the field was trained for,
    ``WarpField.variant``). ``tile_offset_m`` R moves each query's tile centre, which the
    mask reads from, so that the camera lies uniformly within R of it on each axis
    (`rewag_ros.evaluation.view_warp_pairs`).
    """
    table = table or FieldTableConfig()
    if rerank < 0:
        raise ConfigError(f'rerank must be >= 0 (0: the table alone), got {rerank}')
    if field is None:
        field = load_field(weights)
    variant = variant or field.variant

    def gallery(matcher, tiles, mpp):
        if rerank:
            return _CascadeGallery(matcher, tiles, mpp, table, rerank, variant)
        return _TableGallery(matcher, tiles, mpp, table, variant)

    name = f'warp-field-table+teacher@{rerank}' if rerank else 'warp-field-table'
    name += '' if variant == 'rewag' else f' ({variant})'
    return evaluate(data_root, out, field.cfg.view, split=split, seed=seed,
                    max_queries=max_queries, headings=headings, matcher=_FieldMatcher(field),
                    progress=progress, gallery_factory=gallery, name=name,
                    extra={'weights': str(weights), 'table': to_dict(table),
                           'rerank': int(rerank), 'eval_variant': variant,
                           'field_variant': field.variant},
                    tile_offset_m=tile_offset_m)
