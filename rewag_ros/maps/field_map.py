"""
Field map: a warp field tabulated over a tile database's area, in the map frame.

The filter's other measurement source. Where the network compares a particle's pose with its
tile's embedding, a field map scores the particle's pose directly against the frame's ground
columns (`rewag_ros.model.field_table.FieldTable`: a few scalar gathers per particle), and it
works on real imagery (doc/model.md).

* **Built** once per database (``rewag db field``): the imagery of the square around the
  database's bounds is rendered at the field's ``aerial_mpp`` and tabulated. The square
  covers the bounds, so a field map is as large as the database's longer side squared
  (about 145 MB per km² at 112 dims, 64 MB on a 48-dim basis: ``table.basis_dims``);
  ``max_side_m`` bounds it. Built into its database folder, it is written straight into its
  file a band of rows at a time (`rewag_ros.model.field_bands`), so the build's memory is
  that of one band whatever the area, and the free disk space is checked first.
* **Stored** as ``field_map.safetensors`` in the database folder: the table (``z`` in 16 bits,
  the norm grid, and its ``basis`` if it has one), the rendered imagery (``aerial``, RGB at
  the field's ``aerial_mpp``: 12 MB per km² at 0.5 m/px, what `view_at` warps for a
  `rewag_ros.localization.mode_check.ModeCheck`), and in its metadata the field's and the
  table's config, the field's identity and the database's bounds. Written atomically (a
  ``.partial`` file renamed), and ``field_map.yaml`` beside it holds the resolved config.
  Loaded as a memory map (`rewag_ros.io.safetensors_file`): the pages are read where the
  particles look, and shared by every process that opens the map.
* **Scored** in the map frame: particle ``(x, y)`` (ENU, metres) and ENU ``yaw`` become the
  field's ``(east, north)`` from the square's centre and compass heading ``pi/2 - yaw``.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import save_file

from rewag_ros.base.config import check_ranges, dump_config, from_dict, param, to_dict
from rewag_ros.base.errors import ConfigError, DatabaseError, ShapeError
from rewag_ros.base.paths import FIELD_MAP_FILE
from rewag_ros.io.safetensors_file import SafetensorsWriter, data_bytes, open_mapped
from rewag_ros.model.field_ground import field_identity
from rewag_ros.model.field_table import FieldTable, FieldTableConfig
from rewag_ros.model.view_warp import aerial_view, view_reach_m
from rewag_ros.model.warp_field import WarpField, WarpFieldConfig, field_image

FILE_NAME = FIELD_MAP_FILE
CONFIG_NAME = 'field_map.yaml'
FORMAT = 'rewag-field-map-1'


@dataclass(frozen=True)
class FieldMapConfig:
    """How a field map is built over a database."""

    table: FieldTableConfig = field(default_factory=FieldTableConfig)
    max_side_m: float = param(16000.0, 'longest database side a field map is built for (m): '
                              'the map takes about 145 MB of disk per km² of the covering '
                              'square (64 MB on a 48-dim basis), read through a memory map',
                              (50.0, 40000.0))
    workers: int = param(1, 'processes rendering the imagery (forked; each renders 512 px '
                         'blocks)', (1, 64))

    def __post_init__(self):
        check_ranges(self)


class FieldMap:
    """A `FieldTable` of the square around a database's bounds (see module docstring)."""

    def __init__(self, table: FieldTable, centre, bounds, identity: str,
                 aerial: np.ndarray | None = None):
        self.table = table
        # (S, S, 3) uint8 north-up RGB of the table's square, or None (a map without imagery)
        self.aerial = aerial
        self.centre = np.asarray(centre, dtype=np.float64)               # (2,) map frame
        self.bounds = tuple(float(b) for b in bounds)                    # xmin, ymin, xmax, ymax
        self.identity = identity

    @classmethod
    def build(cls, field_model: WarpField, source, bounds,
              cfg: FieldMapConfig = FieldMapConfig(), db_dir: str | Path | None = None,
              progress: bool = False) -> FieldMap:
        """
        Render ``source`` around ``bounds`` (map frame) and tabulate ``field_model`` on it.

        With ``db_dir`` the map is built straight into its file there (`save` in one pass,
        atomically: a band of rows in memory at a time, whatever the map's size) and read
        back memory-mapped; without, it is built in memory.
        """
        xmin, ymin, xmax, ymax = (float(b) for b in bounds)
        side_m = max(xmax - xmin, ymax - ymin)
        if field_model.variant != 'rewag':
            raise ConfigError(f'field map: a {field_model.variant!r} warp field is an ablation '
                              f'for `rewag eval-pairs`; build the map with a rewag field')
        if side_m > cfg.max_side_m:
            raise ConfigError(f'field map: the database is {side_m:.0f} m across, more than '
                              f'max_side_m {cfg.max_side_m:.0f} m (the map would take about '
                              f'{_mb_per_km2(field_model, cfg) * (side_m / 1000) ** 2:.0f} '
                              'MB); raise max_side_m if the '
                              'disk is there, or build the database over a smaller area')
        mpp = field_model.cfg.aerial_mpp
        px = max(16, math.ceil(side_m / mpp))
        side_m = px * mpp
        cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
        fmap = cls(None, (cx, cy), (xmin, ymin, xmax, ymax), field_identity(field_model))
        specs = FieldTable.shapes(field_model.cfg, cfg.table, px)
        specs['aerial'] = (torch.uint8, (px, px, 3))
        if db_dir is None:
            out = {k: torch.zeros(shape, dtype=dt) for k, (dt, shape) in specs.items()}
            fmap._fill(field_model, source, cfg, out, progress)
            return fmap
        path = Path(db_dir) / FILE_NAME
        need = data_bytes(specs)
        free = shutil.disk_usage(Path(db_dir)).free
        if need > free:
            raise DatabaseError(f'field map: {need / 2 ** 30:.1f} GB needed in {db_dir}, '
                                f'{free / 2 ** 30:.1f} GB free')
        with SafetensorsWriter(path, specs, fmap._metadata(field_model.cfg, cfg.table,
                                                           px)) as writer:
            fmap._fill(field_model, source, cfg, {k: writer.tensor(k) for k in specs},
                       progress)
            dump_config(cfg, Path(db_dir) / CONFIG_NAME)
            writer.commit()
        return cls.load(db_dir, fmap.bounds, fmap.identity)

    def _fill(self, field_model: WarpField, source, cfg: FieldMapConfig, out: dict,
              progress: bool) -> None:
        """Render the imagery into ``out['aerial']``, tabulate into the rest; keep both."""
        mpp, px = field_model.cfg.aerial_mpp, out['aerial'].shape[0]
        side_m = px * mpp
        _note(f'field map: rendering {px} x {px} px at {mpp} m/px ({side_m:.0f} m square)')
        img = out['aerial'].numpy()
        _render(source, self.centre[0] - side_m / 2, self.centre[1] + side_m / 2, mpp, px, img,
                progress=progress, workers=cfg.workers)
        _note('field map: tabulating the field (MLP on every cell, then the norm grid)')
        image = img if field_model.cfg.color else field_image(img, mpp, mpp, False)
        self.table = FieldTable(field_model, image, cfg.table, out, progress)
        if self.table.basis is not None:
            out['basis'].copy_(self.table.basis)
        self.aerial = img

    def check_use(self, identity: str, measurement_tiles: int = 1) -> None:
        """Refuse a field of another ``identity``, or a Localizer comparing several tiles."""
        if identity != self.identity:
            raise ConfigError(f'the field map was built with {self.identity}, the weights are '
                              f'{identity}; rebuild it with `rewag db field`')
        if measurement_tiles != 1:
            raise ConfigError('measurement_tiles compares tile embeddings; a field map scores '
                              'each particle at its own pose: set measurement_tiles: 1')

    # ---- scoring -------------------------------------------------------------------------
    def field_poses(self, xy, yaw) -> np.ndarray:
        """Map-frame ``xy (N, 2)`` and ENU ``yaw (N,)`` -> the field's poses ``(N, 3)``."""
        return np.stack(self._field_columns(*self._checked(xy, yaw)), 1).astype(np.float32)

    @staticmethod
    def _checked(xy, yaw) -> tuple[np.ndarray, np.ndarray]:
        """``xy (N, 2)`` and ``yaw`` (one or ``(N,)``) as float64, or `ShapeError`."""
        xy = np.asarray(xy, dtype=np.float64)
        if xy.ndim != 2 or xy.shape[1] != 2:
            raise ShapeError(f'xy: expected (N, 2), got {xy.shape}')
        return xy, np.broadcast_to(np.asarray(yaw, dtype=np.float64), xy.shape[:1])

    def _field_columns(self, xy: np.ndarray, yaw: np.ndarray) -> tuple:
        """Map the checked ``xy``, ``yaw`` to the field's east, north and heading ``(N,)``."""
        # not wrapped to [0, 2 pi): the table reads any heading modulo a turn
        return xy[:, 0] - self.centre[0], xy[:, 1] - self.centre[1], np.pi / 2 - yaw

    def view_at(self, x: float, y: float, yaw: float) -> np.ndarray:
        """
        Warp the imagery into the field's view at map pose (``x``, ``y``, ENU ``yaw``).

        ``(H, W, 3)`` uint8, as `rewag_ros.model.view_warp.aerial_view` renders it (flat
        ground; the camera height the table was laid out for, ``table.camera_height_m`` or the
        field's own); `DatabaseError` for a map stored without imagery.
        """
        if self.aerial is None:
            raise DatabaseError('this field map holds no imagery (built by an older version); '
                                'rebuild it with `rewag db field`')
        e, n, h = (float(v[0]) for v in self._field_columns(*self._checked([[x, y]], [yaw])))
        mpp, view = self.table.field_cfg.aerial_mpp, self.table.view
        side = self.aerial.shape[0]
        half = math.ceil(view_reach_m(view) / mpp) + 2
        if 2 * half >= side:
            return aerial_view(self.aerial, mpp, view, e, n, h)
        # a city's imagery is far larger than what the view reaches (and than cv2.remap
        # takes): warp the square around the pose, filled beyond the imagery as the warp is
        u, v = side / 2 + e / mpp, side / 2 - n / mpp                   # the pose, in pixels
        c0, r0 = round(u) - half, round(v) - half
        crop = np.full((2 * half, 2 * half, 3), view.fill_value, np.uint8)
        a0, b0 = max(r0, 0), max(c0, 0)
        a1, b1 = min(r0 + 2 * half, side), min(c0 + 2 * half, side)
        if a1 > a0 and b1 > b0:
            crop[a0 - r0:a1 - r0, b0 - c0:b1 - c0] = self.aerial[a0:a1, b0:b1]
        return aerial_view(crop, mpp, view, (u - c0 - half) * mpp, (r0 + half - v) * mpp, h)

    def inside(self, xy) -> np.ndarray:
        """Whether points ``(N, 2)`` lie within the database's bounds: bool ``(N,)``."""
        xy = np.asarray(xy, dtype=np.float64)
        xmin, ymin, xmax, ymax = self.bounds
        return (xy[:, 0] >= xmin) & (xy[:, 0] < xmax) & (xy[:, 1] >= ymin) & (xy[:, 1] < ymax)

    def similarity(self, ground, xy, yaw) -> np.ndarray:
        """
        Cosine score ``(N,)`` of ground columns ``(C, D)`` at ``xy (N, 2)``, ENU ``yaw (N,)``.

        NaN outside the database's bounds.
        """
        ground = torch.as_tensor(ground).reshape(-1, ground.shape[-1])
        xy, yaw = self._checked(xy, yaw)
        ok = self.inside(xy)
        out = np.full(len(ok), np.nan)
        # columns, not a (N, 3) array: the table reads them so (no cast-and-transpose)
        if ok.all():                     # the usual case: no copies of the subset
            out[:] = self.table.score_columns(ground, *self._field_columns(xy, yaw)).numpy()
        elif ok.any():
            out[ok] = self.table.score_columns(
                ground, *self._field_columns(xy[ok], yaw[ok])).numpy()
        return out

    # ---- storage ---------------------------------------------------------------------------
    def save(self, db_dir: str | Path, cfg: FieldMapConfig = FieldMapConfig()) -> Path:
        """Write ``field_map.safetensors`` (+ ``field_map.yaml``) into ``db_dir`` atomically."""
        db_dir = Path(db_dir)
        t = self.table
        meta = self._metadata(t.field_cfg, t.cfg, t.side)
        out = db_dir / FILE_NAME
        tmp = out.with_name(out.name + '.partial')
        try:
            state = {'z': t.z, 'norms': t.norms.contiguous()}
            if t.basis is not None:
                state['basis'] = t.basis
            if self.aerial is not None:
                state['aerial'] = torch.from_numpy(np.ascontiguousarray(self.aerial))
            save_file(state, str(tmp), metadata=meta)
            dump_config(cfg, db_dir / CONFIG_NAME)
            tmp.replace(out)
        finally:
            tmp.unlink(missing_ok=True)
        return out

    def _metadata(self, field_cfg: WarpFieldConfig, table_cfg: FieldTableConfig,
                  side: int) -> dict:
        return {'format': FORMAT, 'identity': self.identity,
                'warp_field_config': json.dumps(to_dict(field_cfg)),
                'table_config': json.dumps(to_dict(table_cfg)), 'side_px': str(side),
                'centre': json.dumps(self.centre.tolist()), 'bounds': json.dumps(self.bounds)}

    @classmethod
    def load(cls, db_dir: str | Path, bounds=None, identity: str | None = None) -> FieldMap:
        """
        Read the field map of ``db_dir``; refuse one of other bounds or another field.

        ``bounds``: the database's (a rebuilt database needs a new map); ``identity``:
        `field_identity` of the field in use.
        """
        path = Path(db_dir) / FILE_NAME
        hint = ('build it with `rewag db field --weights FIELD --db DB (--imagery TIF | '
                '--world WORLD)`')
        if not path.is_file():
            raise DatabaseError(f'{Path(db_dir)} has no field map ({FILE_NAME}); {hint}')
        try:
            # memory-mapped: a city's table is read where the particles look, not all at once
            meta, state = open_mapped(path)
        except (OSError, ValueError) as exc:
            raise DatabaseError(f'{path}: not a readable safetensors file ({exc}); '
                                f'{hint}') from exc
        if meta.get('format') != FORMAT or set(state) - {'aerial', 'basis'} != {'z', 'norms'}:
            raise DatabaseError(f'{path}: not a field map (format {meta.get("format")!r}); '
                                f'{hint}')
        try:
            fc = from_dict(WarpFieldConfig, json.loads(meta['warp_field_config']))
            table_cfg = json.loads(meta['table_config'])
            # maps from before basis_dims hold every dim, whatever the default becomes
            table_cfg.setdefault('basis_dims', 0)
            tc = from_dict(FieldTableConfig, table_cfg)
            stored = tuple(json.loads(meta['bounds']))
            table = FieldTable.from_arrays(fc, int(meta['side_px']), state['z'],
                                           state['norms'], tc, state.get('basis'))
            aerial = state['aerial'].numpy() if 'aerial' in state else None
            if aerial is not None and (aerial.dtype != np.uint8 or aerial.ndim != 3
                                       or aerial.shape[2] != 3
                                       or aerial.shape[0] != aerial.shape[1]):
                raise ShapeError(f'aerial: expected a square (S, S, 3) uint8 image, got '
                                 f'{tuple(aerial.shape)} {aerial.dtype}')
            fmap = cls(table, json.loads(meta['centre']), stored, meta['identity'], aerial)
        except (ConfigError, ShapeError, KeyError, ValueError, TypeError, AttributeError) as exc:
            raise DatabaseError(f'{path}: corrupt field map: {exc}; {hint}') from exc
        if bounds is not None and not np.allclose(stored, bounds, atol=1e-6):
            raise DatabaseError(f'{path}: built for bounds {stored}, the database has '
                                f'{tuple(bounds)} (rebuilt since); {hint}')
        if identity is not None and identity != fmap.identity:
            raise DatabaseError(f'{path}: built with the field {fmap.identity}, not with the '
                                f'weights in use ({identity}); {hint}')
        return fmap


def _render(source, x0: float, y1: float, mpp: float, px: int, img: np.ndarray | None = None,
            block: int = 512, progress: bool = False, workers: int = 1) -> np.ndarray:
    """
    North-up ``(px, px, 3)`` uint8 of the square from west ``x0``, north ``y1``, by blocks.

    Into ``img`` when given (a memory map of the field map's file); ``workers`` > 1 renders
    the blocks in that many forked processes, as `rewag db build --workers` does.
    """
    from tqdm import tqdm

    from rewag_ros.maps.tile_db_builder import rendered_blocks
    img = np.empty((px, px, 3), np.uint8) if img is None else img
    # square blocks (a simulator world renders a bounded window at once), the last ones
    # cropped
    at = [(r, c) for r in range(0, px, block) for c in range(0, px, block)]
    jobs = [((x0 + c * mpp, y1 - (r + block) * mpp, x0 + (c + block) * mpp, y1 - r * mpp),
             block) for r, c in at]
    for (r, c), (part, _) in tqdm(zip(at, rendered_blocks(source, jobs, workers)), total=len(at),
                                  desc='field map imagery', unit='block',
                                  disable=not progress):
        img[r:r + block, c:c + block] = part[:px - r, :px - c]
    return img


def _mb_per_km2(field_model: WarpField, cfg: FieldMapConfig) -> float:
    """About how much table a km² takes: 145 MB at 112 dims, less on a basis."""
    dims = field_model.cfg.dims
    return 145.0 * (cfg.table.basis_dims or dims) / 112 * field_model.cfg.directions / 8


def _note(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def open_field(weights, db_dir) -> tuple:
    """
    Warp-field weights + a database with its field map -> ``(FieldGround, db, FieldMap)``.

    What a `Localizer` takes to score particles through the field map; refuses a map built
    for other bounds or with another field.
    """
    from rewag_ros.maps.tile_db import TileDatabase
    from rewag_ros.model.field_ground import FieldGround
    from rewag_ros.model.warp_field import load_field
    db = TileDatabase.open(db_dir)
    ground = FieldGround(load_field(weights), db.tile_size_m)
    return ground, db, FieldMap.load(db_dir, db.bounds, ground.identity)
