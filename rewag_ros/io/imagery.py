"""
Georeferenced satellite imagery (GeoTIFF, any CRS) read window by window into a metric frame.

**Local metric frame.** A raster in any CRS (UTM, Web Mercator, geographic lat/lon, ...) is
presented in the local ENU frame (metres, x east, y north) of a geodetic origin ``(lat0, lon0)``
(default: the raster centre): the ellipsoidal orthographic projection at the origin
(``+proj=ortho +lat_0=lat0 +lon_0=lon0 +ellps=WGS84``), which *is* the horizontal part of the
exact local tangent plane (`rewag_ros.base.geodesy.LocalTangentPlane`, REP-103 map frame) for
points on the ellipsoid (tested to 1e-6 m at 15 km) and the same CRS the simulator writes into
its GeoTIFFs. Unlike a UTM zone, the frame has no grid-convergence rotation: +y is true north at
the origin. Scale distortion is ``1 - cos(d / R)``: 3e-6 at 15 km.

**Windowed reads.** `GeoRaster.render_satellite` takes a square (or rectangular) window in the
local frame, finds the source pixels it needs (bounds densified through the CRS transform),
reads only that window of the file (decimated with area averaging when the output is much
coarser than the source) and warps it with ``rasterio.warp.reproject`` (bilinear). Memory is
bounded by the window, so rasters of any size work.

**Bands.** 1 band (or gray + alpha) -> gray replicated to RGB; 3/4 bands -> the bands whose colour
interpretation is red/green/blue, else bands 1-3; ``bands=(r, g, b)`` (1-based) picks others
(e.g. ``(3, 2, 1)`` for BGR+NIR multispectral), ``bands=(k,)`` one band as gray. Non-``uint8``
data is linearly stretched to 0..255 between the 2nd and 98th percentile of valid pixels
(computed once on a decimated read). Nodata / outside-the-raster pixels are black and reported by
``with_mask=True``.

**Refusals** (`ImageryError` naming the file): unreadable, no CRS, a GeoTIFF shorter than its
own block table says (truncated after a valid header), a read that fails later (corrupt block),
band indices out of range, and an ``origin`` so far from the raster that the local frame's
scale error at the raster's far corner, ``1 - cos(d / R)``, exceeds ``max_distortion``
(default 0.1 %, reached about 285 km from the origin).

**Mosaics.** Several GeoTIFFs sharing a CRS and pixel size (or one ``.vrt``) open as one raster
through a GDAL VRT (`rewag_ros.io.mosaic`).
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Self

import numpy as np

from rewag_ros.base.errors import ImageryError, ShapeError
from rewag_ros.io.mosaic import mosaic_vrt

try:  # rasterio is a hard dependency of GeoTIFF input only
    import rasterio
    from rasterio._err import CPLE_BaseError
    from rasterio.enums import ColorInterp, Resampling
    from rasterio.transform import from_bounds
    from rasterio.warp import reproject, transform_bounds
    from rasterio.warp import transform as warp_transform
    from rasterio.windows import Window
    from rasterio.windows import from_bounds as window_from_bounds
except ImportError:  # pragma: no cover - reported when a GeoTIFF is opened
    rasterio = None

STRETCH_PERCENTILES = (2.0, 98.0)
MAX_DISTORTION = 1e-3         # default limit of the local frame's scale error over the raster
_STATS_MAX_PX = 1024
_EARTH_RADIUS_M = 6371008.8


def local_frame_proj4(lat0: float, lon0: float) -> str:
    """PROJ string of the local metric frame centred at ``(lat0, lon0)`` (degrees)."""
    return (f'+proj=ortho +lat_0={lat0!r} +lon_0={lon0!r} +x_0=0 +y_0=0 '
            '+ellps=WGS84 +units=m +no_defs')


class GeoRaster:
    """
    A GeoTIFF (or a mosaic of several) opened for windowed reads in a local metric frame.

    ``origin``: geodetic origin ``(lat0, lon0)`` of the local frame (default: raster centre), so
    several sources (e.g. a simulator world's GeoTIFF) can share one map frame. ``bands``:
    1-based band indices ``(r, g, b)`` or ``(gray,)`` (default: see module docstring).
    ``max_distortion``: the largest scale error of the local frame accepted over the raster.
    """

    def __init__(self, path: str | Path | list, origin: tuple[float, float] | None = None,
                 bands: tuple[int, ...] | None = None, max_distortion: float = MAX_DISTORTION):
        if rasterio is None:
            raise ImageryError('reading GeoTIFFs needs rasterio (pip install rasterio)')
        paths = [Path(p) for p in path] if isinstance(path, (list, tuple)) else [Path(path)]
        if not paths:
            raise ImageryError('no imagery files given')
        self.paths = paths
        self.path = paths[0]
        self.label = str(self.path) if len(paths) == 1 else \
            f'the mosaic of {", ".join(str(p) for p in paths)}'
        for p in paths:
            if not p.is_file():
                raise ImageryError(f'imagery file {p} does not exist')
            if len(paths) > 1:
                self._check_blocks(p)
        self._target = str(self.path) if len(paths) == 1 else mosaic_vrt(paths)
        try:
            self._ds = rasterio.open(self._target)
        except rasterio.errors.RasterioIOError as exc:
            raise ImageryError(f'cannot read {self.label} as a raster: {exc}') from exc
        try:
            with self._read_errors('its metadata'):
                self._set_up(origin, bands, max_distortion)
        except BaseException:
            self.close()
            raise

    def _set_up(self, origin, bands, max_distortion: float) -> None:
        ds = self._ds
        if len(self.paths) == 1:
            self._check_blocks(self.path, ds)
        if ds.crs is None:
            gtiff = ds.driver == 'GTiff'
            if gtiff and ds.get_tag_item('BLOCK_OFFSET_0_0', 'TIFF', bidx=1) is None:
                raise ImageryError(f'{self.path} has neither a CRS nor a readable block table: '
                                   'the file is truncated or corrupt; re-download or re-export '
                                   'it')
            raise ImageryError(f'{self.path} has no CRS: georeference it first (gdal_edit -a_srs)')
        if ds.count < 1:
            raise ImageryError(f'{self.path} has no bands')
        self.src_crs = ds.crs
        if origin is None:
            lon_b = transform_bounds(ds.crs, 'EPSG:4326', *ds.bounds, densify_pts=21)
            origin = ((lon_b[1] + lon_b[3]) / 2.0, (lon_b[0] + lon_b[2]) / 2.0)
        self.geo_origin = (float(origin[0]), float(origin[1]))
        self.distortion = self._check_distortion(max_distortion)
        self.local_crs = rasterio.crs.CRS.from_proj4(local_frame_proj4(*self.geo_origin))
        self.bands = self._pick_bands(bands)
        self._nodata = ds.nodata
        self._alpha = self._alpha_band()
        self.bounds = self._inscribed_local_bounds()
        self.native_mpp = self._native_mpp()
        self.stretch = None if ds.dtypes[0] == 'uint8' else self._stretch_limits()

    # ---- set-up ---------------------------------------------------------------------------
    @staticmethod
    def _check_blocks(path: Path, ds=None) -> None:
        """Refuse a GeoTIFF whose last block of any band ends past the end of the file."""
        if ds is None:
            try:
                with rasterio.open(path) as opened:
                    return GeoRaster._check_blocks(path, opened)
            except rasterio.errors.RasterioIOError as exc:
                raise ImageryError(f'cannot read {path} as a raster: {exc}') from exc
        if ds.driver != 'GTiff':
            return None
        size = path.stat().st_size
        for b, (bh, bw) in zip(ds.indexes, ds.block_shapes):
            col, row = -(-ds.width // bw) - 1, -(-ds.height // bh) - 1
            off = ds.get_tag_item(f'BLOCK_OFFSET_{col}_{row}', 'TIFF', bidx=b)
            nbytes = ds.get_tag_item(f'BLOCK_SIZE_{col}_{row}', 'TIFF', bidx=b)
            if off and nbytes and int(off) + int(nbytes) > size:
                raise ImageryError(
                    f'{path} is truncated: {size} bytes, but its band {b} ends at byte '
                    f'{int(off) + int(nbytes)}; re-download or re-export the file')
        return None

    def _check_distortion(self, limit: float) -> float:
        """Scale error ``1 - cos(d / R)`` of the local frame at the raster's farthest point."""
        ds = self._ds
        left, bottom, right, top = ds.bounds
        t = np.linspace(0.0, 1.0, 21)
        xs = np.concatenate([left + t * (right - left), left + t * (right - left),
                             np.full_like(t, left), np.full_like(t, right)])
        ys = np.concatenate([np.full_like(t, bottom), np.full_like(t, top),
                             bottom + t * (top - bottom), bottom + t * (top - bottom)])
        lon, lat = (np.radians(v) for v in warp_transform(ds.crs, 'EPSG:4326', xs, ys))
        lat0, lon0 = np.radians(self.geo_origin)
        cos_c = np.sin(lat0) * np.sin(lat) + np.cos(lat0) * np.cos(lat) * np.cos(lon - lon0)
        err = float(1.0 - np.min(np.clip(cos_c, -1.0, 1.0)))
        if err > limit:
            far_km = float(np.arccos(1.0 - err)) * _EARTH_RADIUS_M / 1000.0
            ok_km = float(np.arccos(1.0 - limit)) * _EARTH_RADIUS_M / 1000.0
            raise ImageryError(
                f'{self.label}: the origin {self.geo_origin} is {far_km:.0f} km from the '
                f'imagery\'s far corner, where the local map frame is {100 * err:.2g} % out of '
                f'scale (limit {100 * limit:.2g} %); use an origin within {ok_km:.0f} km of '
                'the imagery, or none (the raster centre)')
        return err

    def _pick_bands(self, bands: tuple[int, ...] | None) -> tuple[int, int, int]:
        ds = self._ds
        if bands is not None:
            bands = tuple(int(b) for b in bands)
            if len(bands) not in (1, 3) or not all(1 <= b <= ds.count for b in bands):
                names = ', '.join(self.band_names(ds.indexes))
                raise ImageryError(
                    f'{self.label} has {ds.count} band(s) ({names}): bands {list(bands)} must '
                    f'be 1 or 3 band numbers from 1 to {ds.count}')
            return bands * 3 if len(bands) == 1 else bands
        interp = list(ds.colorinterp)
        if ds.count >= 3:
            want = [ColorInterp.red, ColorInterp.green, ColorInterp.blue]
            if all(c in interp for c in want):
                return tuple(interp.index(c) + 1 for c in want)
            return 1, 2, 3
        return 1, 1, 1

    def band_names(self, indexes=None) -> list[str]:
        """Colour interpretation of bands ``indexes`` (1-based; default: the bands used)."""
        interp = self._ds.colorinterp
        return [interp[b - 1].name for b in (self.bands if indexes is None else indexes)]

    def band_summary(self) -> str:
        """One line naming the bands used, e.g. ``bands 3, 2, 1 (red, green, blue) of 4 (...)``."""
        n = self._ds.count
        every = ', '.join(self.band_names(range(1, n + 1)))
        if len(set(self.bands)) == 1:
            return f'band {self.bands[0]} ({self.band_names()[0]}) as gray, of {n} ({every})'
        return (f'bands {", ".join(map(str, self.bands))} ({", ".join(self.band_names())}) of '
                f'{n} ({every})')

    def _alpha_band(self) -> int | None:
        interp = list(self._ds.colorinterp)
        return interp.index(ColorInterp.alpha) + 1 if ColorInterp.alpha in interp else None

    def _inscribed_local_bounds(self) -> tuple[float, float, float, float]:
        """Axis-aligned box in the local frame inside the (slightly rotated) raster footprint."""
        ds = self._ds
        left, bottom, right, top = ds.bounds
        n = 21
        t = np.linspace(0.0, 1.0, n)
        edges = {'W': (np.full(n, left), bottom + t * (top - bottom)),
                 'E': (np.full(n, right), bottom + t * (top - bottom)),
                 'S': (left + t * (right - left), np.full(n, bottom)),
                 'N': (left + t * (right - left), np.full(n, top))}
        out = {k: warp_transform(ds.crs, self.local_crs, list(x), list(y))
               for k, (x, y) in edges.items()}
        xmin = max(out['W'][0])
        xmax = min(out['E'][0])
        ymin = max(out['S'][1])
        ymax = min(out['N'][1])
        if not (xmax > xmin and ymax > ymin):
            raise ImageryError(f'{self.path}: footprint is degenerate in the local frame')
        return float(xmin), float(ymin), float(xmax), float(ymax)

    def _native_mpp(self) -> float:
        """Metres per source pixel in the local frame, measured at the raster centre."""
        ds = self._ds
        c, r = ds.width / 2.0, ds.height / 2.0
        pts = [ds.transform @ p for p in ((c, r), (c + 1, r), (c, r + 1))]
        xs, ys = warp_transform(ds.crs, self.local_crs, [p[0] for p in pts], [p[1] for p in pts])
        dx = np.hypot(xs[1] - xs[0], ys[1] - ys[0])
        dy = np.hypot(xs[2] - xs[0], ys[2] - ys[0])
        return float(np.sqrt(dx * dy))

    def _stretch_limits(self) -> tuple[float, float]:
        ds = self._ds
        scale = max(1.0, max(ds.width, ds.height) / _STATS_MAX_PX)
        shape = (max(1, int(ds.height / scale)), max(1, int(ds.width / scale)))
        idx = sorted(set(self.bands))
        with self._read_errors('the pixel statistics'):
            data = ds.read(idx, out_shape=(len(idx),) + shape, resampling=Resampling.nearest,
                           masked=True)
        valid = np.ma.compressed(data).astype(np.float64)
        if valid.size == 0:
            raise ImageryError(f'{self.label}: every pixel is nodata')
        lo, hi = np.percentile(valid, STRETCH_PERCENTILES)
        if hi <= lo:
            hi = lo + 1.0
        return float(lo), float(hi)

    @contextmanager
    def _read_errors(self, what: str):
        """Turn a GDAL read failure (truncated or corrupt data) into one `ImageryError`."""
        try:
            yield
        except (rasterio.errors.RasterioError, CPLE_BaseError) as exc:
            cause = exc.__cause__ or exc.__context__ or exc
            raise ImageryError(f'{self.label}: reading {what} failed ({cause}); the file is '
                               'truncated or corrupt: re-download or re-export it') from exc

    # ---- reading ----------------------------------------------------------------------------
    def describe(self) -> dict:
        """Metadata for the tile database (JSON-safe)."""
        n = self._ds.count
        desc = {'type': 'geotiff' if len(self.paths) == 1 else 'geotiff_mosaic',
                'path': str(self.path.resolve()),
                'src_crs': self.src_crs.to_string(), 'local_crs': self.local_crs.to_proj4(),
                'geo_origin': list(self.geo_origin), 'bounds': list(self.bounds),
                'native_mpp': self.native_mpp, 'bands': list(self.bands),
                'band_interp': self.band_names(), 'band_count': n,
                'all_band_interp': self.band_names(range(1, n + 1)),
                'grid_distortion': self.distortion,
                'stretch': None if self.stretch is None else list(self.stretch),
                'size_px': [self._ds.width, self._ds.height], 'dtype': self._ds.dtypes[0]}
        if len(self.paths) > 1:
            desc['paths'] = [str(p.resolve()) for p in self.paths]
        return desc

    def _to_uint8(self, data: np.ndarray) -> np.ndarray:
        if self.stretch is None:
            return np.clip(data, 0, 255).astype(np.uint8)
        lo, hi = self.stretch
        return np.clip((data - lo) * (255.0 / (hi - lo)), 0, 255).astype(np.uint8)

    def render_satellite(self, xmin: float, ymin: float, xmax: float, ymax: float, px: int,
                         py: int | None = None, with_mask: bool = False):
        """
        Local-frame window -> north-up RGB ``(py, px, 3)`` uint8 (``py`` defaults to ``px``).

        With ``with_mask=True`` also returns a bool ``(py, px)`` mask of pixels with imagery.
        """
        py = px if py is None else py
        if px < 1 or py < 1 or not (xmax > xmin and ymax > ymin):
            raise ShapeError(f'bad window ({xmin}, {ymin}, {xmax}, {ymax}) at {px}x{py} px')
        ds = self._ds
        dst_transform = from_bounds(xmin, ymin, xmax, ymax, px, py)
        dst_mpp = min((xmax - xmin) / px, (ymax - ymin) / py)
        sb = transform_bounds(self.local_crs, ds.crs, xmin, ymin, xmax, ymax, densify_pts=21)
        win = window_from_bounds(*sb, transform=ds.transform)
        c0 = max(0, int(np.floor(win.col_off)) - 2)
        r0 = max(0, int(np.floor(win.row_off)) - 2)
        c1 = min(ds.width, int(np.ceil(win.col_off + win.width)) + 2)
        r1 = min(ds.height, int(np.ceil(win.row_off + win.height)) + 2)
        win = Window(c0, r0, c1 - c0, r1 - r0) if (c1 > c0 and r1 > r0) else None
        out = np.zeros((3, py, px), dtype=np.float32)
        valid = np.zeros((py, px), dtype=np.float32)
        if win is not None:
            with self._read_errors(f'window {win.col_off}, {win.row_off} '
                                   f'({win.width} x {win.height} px)'):
                self._warp(win, dst_transform, dst_mpp, out, valid)
        ok = valid > 0.5
        rgb = self._to_uint8(np.where(valid > 1e-3, out / np.maximum(valid, 1e-3), 0.0))
        rgb = np.ascontiguousarray(np.moveaxis(rgb, 0, -1))
        rgb[~ok] = 0
        return (rgb, ok) if with_mask else rgb

    def _warp(self, win, dst_transform, dst_mpp: float, out: np.ndarray,
              valid: np.ndarray) -> None:
        """Read source window ``win`` and reproject it into ``out`` (3 planes) and ``valid``."""
        ds = self._ds
        factor = max(1, int(dst_mpp / max(self.native_mpp, 1e-9) / 2.0))
        shape = (max(1, int(np.ceil(win.height / factor))),
                 max(1, int(np.ceil(win.width / factor))))
        idx = sorted(set(self.bands))
        data = ds.read(idx, window=win, out_shape=(len(idx),) + shape,
                       resampling=Resampling.average if factor > 1 else Resampling.nearest,
                       masked=True)
        mask = ~np.ma.getmaskarray(data).any(axis=0)
        if self._alpha is not None:
            alpha = ds.read(self._alpha, window=win, out_shape=shape,
                            resampling=Resampling.nearest)
            mask &= alpha > 0
        src_transform = ds.window_transform(win) @ rasterio.Affine.scale(
            win.width / shape[1], win.height / shape[0])
        filled = np.ma.filled(data.astype(np.float32), 0.0)
        planes = [filled[idx.index(b)] for b in self.bands]
        kw = {'src_transform': src_transform, 'src_crs': ds.crs,
              'dst_transform': dst_transform, 'dst_crs': self.local_crs}
        for c in range(3):
            reproject(planes[c], out[c], resampling=Resampling.bilinear, **kw)
        reproject(mask.astype(np.float32), valid, resampling=Resampling.bilinear, **kw)

    def reopen(self) -> None:
        """Open a fresh dataset handle (in a forked process: GDAL handles are per process)."""
        self._ds = rasterio.open(self._target)

    def close(self) -> None:
        """Close the underlying dataset."""
        if getattr(self, '_ds', None) is not None:
            self._ds.close()
            self._ds = None

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
