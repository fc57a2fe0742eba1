"""
Building tile databases: render satellite footprints once, embed them with one or more models.

`build_many` is what `build` and ``rewag db build`` run. Giving several models
(e.g. the ``rewag`` / ``heading_only`` / ``wag`` ablations, which have separate satellite
branches) renders every footprint once and embeds it with each model into its own database.

Footprints (the model's ``sat_footprint_m`` square around each tile centre) are cut out of
blocks of ``block_tiles x block_tiles`` tiles rendered at once when the tile and the margin are a
whole number of pixels (60 m tiles, 120 m footprint, 128 px: 64 px + 32 px): overlapping
footprints are not re-rendered (4x fewer pixels), and the imagery is seamless like a real
satellite mosaic. Otherwise tiles render one by one.

Rendering dominates the build time (the tiny model embeds > 1000 tiles/s), so with
``workers > 1`` the blocks are rendered by forked worker processes (each re-opens a GeoTIFF) and
consumed in the same order: the database is byte-identical to a one-process build.

**Atomic.** Each database is written into a hidden sibling folder (``.NAME.building-*``) and
renamed to ``out`` only when complete, so a failed or interrupted build leaves nothing that
`TileDatabase.open` accepts and an existing database at ``out`` untouched (a rebuild replaces
it at the end; its drivable map is kept when the area and origin are unchanged). A folder that
holds anything but tile-database files is never replaced.

**Imagery checks.** Before anything is written, imagery coarser than the model's metres per
pixel by more than ``max_upsample`` is refused unless ``allow_upsample`` (then warned), and the
bands used are printed (`open_imagery` applies ``bands`` and ``max_grid_distortion``).
"""

from __future__ import annotations

import itertools
import multiprocessing
import shutil
import sys
import time
from collections import deque
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from rewag_ros.base.config import dump_config, param, replace, to_dict
from rewag_ros.base.errors import ConfigError, DatabaseError
from rewag_ros.io.image_file import write_rgb
from rewag_ros.maps.db_staging import BUILD_CONFIG_NAME, check_target, commit, staging
from rewag_ros.maps.tile_db import (
    EMB_NAME,
    OVERVIEW_NAME,
    TileDatabase,
    frame_description,
    grid_for,
    model_geometry,
    source_description,
    write_metadata,
)
from rewag_ros.maps.tile_grid import TileGrid

_f = param   # a field with its description and range (`rewag_ros.base.config.param`)


@dataclass(frozen=True)
class DbBuildConfig:
    """How a database is cut and embedded."""

    tile_size_m: float | None = _f(None, "side of a tile (m); unset: the model's tile size (no "
                                   'other is allowed)', (0, None))
    batch_size: int = _f(32, 'footprints embedded per model call', (1, None))
    bounds: tuple[float, float, float, float] | None = _f(
        None, 'sub-area (xmin, ymin, xmax, ymax) in map-frame metres; none: the whole source')
    min_valid_fraction: float = _f(
        0.5, 'a tile is valid when at least this fraction of its core has imagery', (0, 1))
    overview_max_px: int = _f(2048, 'longest side of overview.png (px)', (1, None))
    block_tiles: int = _f(8, 'render blocks of N x N tiles at once (1: tile by tile)', (1, None))
    cover: str = _f('full', "full: whole tiles covering the bounds, centred; inside: only "
                    'tiles within them')
    show_progress: bool = _f(True, 'show a progress bar')
    workers: int = _f(1, 'processes rendering blocks in parallel (output identical)', (1, None))
    bands: tuple[int, ...] | None = _f(
        None, 'imagery bands, 1-based: (r, g, b) or (gray,); none: the red/green/blue bands by '
        'colour interpretation, else 1-3 (a 1-band raster: gray)')
    max_upsample: float = _f(
        2.0, "refuse imagery coarser than the model's m/px by more than this factor", (1, None))
    allow_upsample: bool = _f(False, 'build past max_upsample anyway (with a warning)')
    max_grid_distortion: float = _f(
        1e-3, "largest scale error of the local map frame over the imagery (the origin's "
        'distance to the far corner d: 1 - cos(d / R))', (0, 1))

    def __post_init__(self):
        if self.cover not in ('full', 'inside'):
            raise ConfigError(f"cover must be 'full' or 'inside', got {self.cover!r}")
        if self.batch_size < 1 or self.block_tiles < 1 or self.workers < 1:
            raise ConfigError('batch_size, block_tiles and workers must be >= 1')
        if self.bands is not None and (len(self.bands) not in (1, 3)
                                       or min(self.bands) < 1):
            raise ConfigError(f'bands must be 1 or 3 band numbers >= 1 (1-based), got '
                              f'{list(self.bands)}')
        if self.max_upsample < 1.0 or not 0.0 < self.max_grid_distortion < 1.0:
            raise ConfigError('max_upsample must be >= 1 and max_grid_distortion in (0, 1)')


def open_imagery(paths, cfg: DbBuildConfig | None = None,
                 origin: tuple[float, float] | None = None):
    """Open GeoTIFF(s) (several: one mosaic) as a `GeoRaster` with ``cfg``'s bands and limit."""
    from rewag_ros.io.imagery import GeoRaster
    cfg = cfg or DbBuildConfig()
    return GeoRaster(paths, origin=origin, bands=cfg.bands,
                     max_distortion=cfg.max_grid_distortion)


def build(source: Any, model, out: str | Path, cfg: DbBuildConfig | None = None,
          weights_path: str | Path | None = None) -> TileDatabase:
    """Cut ``source`` into tiles, embed them with ``model`` in batches, write ``out``."""
    return build_many(source, [(model, out, weights_path)], cfg)[0]


def build_many(source: Any, targets: list[tuple[Any, str | Path, str | Path | None]],
               cfg: DbBuildConfig | None = None) -> list[TileDatabase]:
    """Embed ``source`` with every ``(model, out_dir, weights_path)``; return the opened DBs."""
    cfg = cfg or DbBuildConfig()
    if not targets:
        raise DatabaseError('no model to build a database with')
    geoms = [model_geometry(m) for m, _, _ in targets]
    geom = geoms[0]
    if cfg.tile_size_m is None:
        cfg = replace(cfg, tile_size_m=geom['tile_size_m'])
    if any({k: g[k] for k in g if k != 'embedding_dim'} !=
           {k: geom[k] for k in geom if k != 'embedding_dim'} for g in geoms):
        raise DatabaseError(f'models with different tile geometry cannot share a build: {geoms}')
    if abs(cfg.tile_size_m - geom['tile_size_m']) > 1e-9:
        raise DatabaseError(f'the model was trained for {geom["tile_size_m"]} m tiles, '
                            f'not {cfg.tile_size_m} m: pose offsets are normalised by the '
                            'tile size, so the database must use the model\'s tile size')
    bounds = cfg.bounds or tuple(float(v) for v in source.bounds)
    grid = grid_for(bounds, cfg.tile_size_m, cfg.cover)
    _check_imagery(source, geom, cfg)
    finals = [Path(out) for _, out, _ in targets]
    if len({p.resolve() for p in finals}) != len(finals):
        raise DatabaseError(f'the same output folder is given twice: {finals}')
    for out in finals:
        check_target(out)
    identities = [m.identity for m, _, _ in targets]
    outs = []
    try:
        for out in finals:
            outs.append(staging(out))
        try:
            _write(source, targets, geoms, identities, grid, outs, cfg)
        except OSError as exc:          # disk full, permissions: nothing is kept
            raise DatabaseError(f'writing the database {finals[0]} failed: {exc}') from exc
        for tmp, out in zip(outs, finals):
            commit(tmp, out, grid, frame_description(source)['geo_origin'])
    except BaseException:
        for tmp in outs:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    return [TileDatabase.open(out, model=model, model_identity=identity)
            for (model, _, _), out, identity in zip(targets, finals, identities)]


def _write(source, targets: list, geoms: list[dict], identities: list[str], grid: TileGrid,
           outs: list[Path], cfg: DbBuildConfig) -> None:
    """Render, embed and write every database's files into its folder in ``outs``."""
    import torch
    from tqdm import tqdm

    geom = geoms[0]
    t_count = grid.num_tiles
    embs = [np.lib.format.open_memmap(out / EMB_NAME, mode='w+', dtype=np.float16,
                                      shape=(t_count, g['embedding_dim']))
            for out, g in zip(outs, geoms)]
    valid = np.zeros(t_count, dtype=bool)
    k = int(np.clip(cfg.overview_max_px // max(grid.nx, grid.ny), 1, 64))
    overview = np.zeros((grid.ny * k, grid.nx * k, 3), np.uint8)
    foot, px, s = geom['sat_footprint_m'], geom['sat_px'], cfg.tile_size_m
    lo = round((foot - s) / 2 / foot * px) if foot > s else 0
    core = slice(lo, px - lo) if px - lo > lo else slice(None)
    t0 = time.perf_counter()
    render_s = embed_s = 0.0
    bar = tqdm(total=t_count, desc='embedding tiles', unit='tile',
               disable=not cfg.show_progress)
    footprints = iter_footprints(source, grid, foot, px, cfg.block_tiles, cfg.workers)
    try:
        while True:
            tr = time.perf_counter()
            chunk = [f for _, f in zip(range(cfg.batch_size), footprints)]
            if not chunk:
                break
            batch = np.array([tid for tid, _, _ in chunk])
            for tid, img, mask in chunk:
                frac = 1.0 if mask is None else float(np.mean(mask[core, core]))
                valid[tid] = frac >= cfg.min_valid_fraction
                ix, iy = tid % grid.nx, tid // grid.nx
                row = (grid.ny - 1 - iy) * k
                overview[row:row + k, ix * k:(ix + 1) * k] = cv2.resize(
                    img[core, core], (k, k), interpolation=cv2.INTER_AREA)
            te = time.perf_counter()
            render_s += te - tr
            for (model, _, _), emb in zip(targets, embs):
                inputs = torch.stack([model.prepare_satellite(img) for _, img, _ in chunk])
                with torch.no_grad():
                    emb[batch] = model.embed_satellite(inputs).cpu().numpy().astype(np.float16)
            embed_s += time.perf_counter() - te
            bar.update(len(batch))
    finally:
        footprints.close()
        bar.close()
    elapsed = time.perf_counter() - t0
    for (model, _, weights), out, emb, identity in zip(targets, outs, embs, identities):
        emb.flush()
        write_rgb(out / OVERVIEW_NAME, overview, 'overview', error=DatabaseError)
        build = {**to_dict(cfg), 'seconds': elapsed, 'render_seconds': render_s,
                 'embed_seconds': embed_s, 'models_in_build': len(targets),
                 'tiles_per_second': t_count / max(elapsed, 1e-9)}
        write_metadata(out, grid, model, identity, frame_description(source),
                       source_description(source), build, valid, weights,
                       overview_px_per_tile=k)
        dump_config(cfg, out / BUILD_CONFIG_NAME)
    del embs


def _label(source) -> str:
    return str(getattr(source, 'label', None) or getattr(source, 'path', None)
               or type(source).__name__)


def _note(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _check_imagery(source, geom: dict, cfg: DbBuildConfig) -> None:
    """Refuse (or warn about) imagery upsampled past ``max_upsample``; say which bands."""
    if hasattr(source, 'band_summary'):
        hint = '' if cfg.bands is not None else ' (choose others with --bands / bands:)'
        _note(f'imagery {_label(source)}: {source.band_summary()}{hint}')
    native = getattr(source, 'native_mpp', None)
    if native is None:
        return
    model_mpp = geom['sat_footprint_m'] / geom['sat_px']
    factor = float(native) / model_mpp
    if factor <= cfg.max_upsample:
        return
    msg = (f'{_label(source)} has {native:.2f} m/px but the model sees {model_mpp:.3f} m/px: '
           f'every tile would be upsampled {factor:.1f}x (more than {cfg.max_upsample:g}x) '
           'and blurred')
    if not cfg.allow_upsample:
        raise DatabaseError(f'{msg}; use imagery of at most {cfg.max_upsample * model_mpp:.2f} '
                            'm/px, or build anyway with --allow-upsample (allow_upsample: true)')
    _note(f'warning: {msg} (building anyway: allow_upsample)')


def _render(source, box, px: int) -> tuple[np.ndarray, np.ndarray | None]:
    out = source.render_satellite(*box, px, **_mask_kw(source))
    img, mask = out if isinstance(out, tuple) else (out, None)
    img = np.asarray(img)
    if img.shape != (px, px, 3) or img.dtype != np.uint8:
        raise DatabaseError(f'source rendered {img.shape} {img.dtype}, expected '
                            f'({px}, {px}, 3) uint8')
    return img, mask


def iter_footprints(source, grid: TileGrid, foot: float, px: int, block: int,
                    workers: int = 1):
    """
    Yield ``(tile id, footprint (px, px, 3) uint8, mask or None)`` for every tile, row-major.

    See the module docstring for the block rendering and ``workers``.
    """
    s = grid.tile_size_m
    ppm = px / foot
    tile_px, margin_px = s * ppm, (foot - s) / 2 * ppm
    aligned = (abs(tile_px - round(tile_px)) < 1e-6 and abs(margin_px - round(margin_px)) < 1e-6
               and margin_px >= 0)
    if block <= 1 or not aligned:
        boxes = []
        for tid in range(grid.num_tiles):
            cx, cy = grid.center_of_flat([tid])[0]
            boxes.append(((cx - foot / 2, cy - foot / 2, cx + foot / 2, cy + foot / 2), px))
        for tid, (img, mask) in enumerate(rendered_blocks(source, boxes, workers)):
            yield tid, img, mask
        return
    tile_px, margin_px = round(tile_px), round(margin_px)
    big = block * tile_px + 2 * margin_px
    m = (foot - s) / 2
    starts = [(bx, by) for by in range(0, grid.ny, block) for bx in range(0, grid.nx, block)]
    side = block * s + 2 * m
    corners = [(grid.x0 + bx * s - m, grid.y0 + by * s - m) for bx, by in starts]
    boxes = [((x0, y0, x0 + side, y0 + side), big) for x0, y0 in corners]
    for (bx, by), (img, mask) in zip(starts, rendered_blocks(source, boxes, workers)):
        for iy in range(by, min(by + block, grid.ny)):
            r0 = (by + block - 1 - iy) * tile_px
            for ix in range(bx, min(bx + block, grid.nx)):
                c0 = (ix - bx) * tile_px
                cut = (slice(r0, r0 + px), slice(c0, c0 + px))
                yield (iy * grid.nx + ix, np.ascontiguousarray(img[cut]),
                       None if mask is None else mask[cut])


_WORKER_SOURCE: Any = None


def _worker_init(source) -> None:
    global _WORKER_SOURCE
    if hasattr(source, 'reopen'):        # a GDAL handle must not be shared across a fork
        source.reopen()
    _WORKER_SOURCE = source


def _worker_render(job) -> tuple[np.ndarray, np.ndarray | None]:
    box, px = job
    return _render(_WORKER_SOURCE, box, px)


def rendered_blocks(source, jobs: list, workers: int):
    """
    ``_render`` every ``(box, px)`` job in order, in ``workers`` forked processes if > 1.

    At most ``2 * workers`` jobs are in flight, so rendered blocks never pile up ahead of the
    embedding. On an error (or when the consumer stops) the pending jobs are cancelled and the
    running ones finish: the workers are never killed, because `multiprocessing.Pool.terminate`
    can kill one that holds a result queue's lock and then hang forever.
    """
    if workers <= 1 or len(jobs) < 2:
        for box, px in jobs:
            yield _render(source, box, px)
        return
    n = min(workers, len(jobs))
    ctx = multiprocessing.get_context('fork')   # the source is inherited, not serialised
    pool = ProcessPoolExecutor(n, mp_context=ctx, initializer=_worker_init, initargs=(source,))
    try:
        todo, flight = iter(jobs), deque()
        for job in itertools.islice(todo, 2 * n):
            flight.append(pool.submit(_worker_render, job))
        while flight:
            result = flight.popleft().result()
            job = next(todo, None)           # jobs are (box, px) tuples, never None
            if job is not None:
                flight.append(pool.submit(_worker_render, job))
            yield result
    except BrokenProcessPool as e:
        raise DatabaseError(f'a tile render worker died ({e}); rebuild with --workers 1 to see '
                            'the error in this process') from None
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _mask_kw(source) -> dict:
    """Ask a `GeoRaster` for its validity mask (simulator worlds always have imagery)."""
    from rewag_ros.io.imagery import GeoRaster
    return {'with_mask': True} if isinstance(source, GeoRaster) else {}


def main(cfg: DbBuildConfig, weights: str | Path | list | None, out: str | Path | list,
         source: Any, model=None) -> Path:
    """
    Build tile DB(s) from an opened ``source`` (a `GeoRaster`, a simulator world); return ``out``.

    ``weights`` / ``out`` may be equally long lists: the footprints are rendered once and
    embedded by each model into its own database (returns the first ``out``).
    """
    weights_l = list(weights) if isinstance(weights, (list, tuple)) else [weights]
    outs = list(out) if isinstance(out, (list, tuple)) else [out]
    if len(weights_l) != len(outs):
        raise DatabaseError(f'{len(weights_l)} weights but {len(outs)} output directories')
    if model is not None:
        models = [model]
    else:
        from rewag_ros.model import load_model
        if any(w is None for w in weights_l):
            raise DatabaseError('no weights given (--weights)')
        models = [load_model(w) for w in weights_l]
    build_many(source, list(zip(models, outs, weights_l)), cfg)
    return Path(outs[0])
