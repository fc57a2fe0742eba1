"""GeoTIFF refusals and choices: truncated/corrupt files, bands, far origins, mosaics."""

from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.enums import ColorInterp
from rasterio.transform import from_origin
from rasterio.windows import Window

from rewag_ros.base.errors import ImageryError
from rewag_ros.io.imagery import GeoRaster
from rewag_ros.io.mosaic import mosaic_vrt

SPACENET = Path(__file__).resolve().parents[2] / 'shared' / 'data' / \
    'spacenet_atlanta_pan_0p5m.tif'
if not SPACENET.is_file():
    SPACENET = Path('/work/shared/data/spacenet_atlanta_pan_0p5m.tif')


def truncated_copy(src: Path, out: Path, keep: float = 0.5) -> Path:
    """Copy the first ``keep`` of ``src``'s bytes: the TIFF header and block table survive."""
    data = src.read_bytes()
    out.write_bytes(data[:int(len(data) * keep)])
    return out


def corrupt_block_tiff(out: Path, row_block: int = 12) -> Path:
    """Write a deflate uint8 GeoTIFF whose strip ``row_block`` is garbage (size intact)."""
    data = np.random.default_rng(0).integers(1, 255, (1, 400, 400), dtype=np.uint8)
    with rasterio.open(out, 'w', driver='GTiff', width=400, height=400, count=1, dtype='uint8',
                       crs='EPSG:32616', transform=from_origin(733601.0, 3725139.0, 0.5, 0.5),
                       compress='deflate', blockysize=16) as ds:
        ds.write(data)
    with rasterio.open(out) as ds:
        off = int(ds.get_tag_item(f'BLOCK_OFFSET_0_{row_block}', 'TIFF', bidx=1))
        size = int(ds.get_tag_item(f'BLOCK_SIZE_0_{row_block}', 'TIFF', bidx=1))
    raw = bytearray(out.read_bytes())
    raw[off:off + size] = b'\x55' * size
    out.write_bytes(bytes(raw))
    return out


def spacenet_halves(tmp_path: Path) -> list[Path]:
    """Cut the SpaceNet raster into a west and an east GeoTIFF (pixel-aligned, nodata kept)."""
    outs = []
    with rasterio.open(SPACENET) as ds:
        for name, win in (('west.tif', Window(0, 0, 430, 900)),
                          ('east.tif', Window(430, 0, 470, 900))):
            prof = ds.profile | {'width': win.width, 'height': win.height,
                                 'transform': ds.window_transform(win)}
            with rasterio.open(tmp_path / name, 'w', **prof) as out:
                out.write(ds.read(window=win))
            outs.append(tmp_path / name)
    return outs


def test_truncated_geotiff_with_intact_header(tmp_path):
    cut = truncated_copy(SPACENET, tmp_path / 'cut.tif')
    with rasterio.open(cut) as ds:          # GDAL itself opens it: the header survived
        assert ds.shape == (900, 900)
    with pytest.raises(ImageryError, match=r'cut\.tif is truncated: 811086 bytes.*re-download'):
        GeoRaster(cut)
    for keep, match in ((100, r'cannot read .*head\.tif as a raster'),    # inside the IFD
                        (1000, r'head\.tif has neither a CRS nor a readable block table'),
                        (5000, r'head\.tif is truncated: 5000 bytes')):
        head = truncated_copy(SPACENET, tmp_path / 'head.tif', keep=keep / 1622172)
        with pytest.raises(ImageryError, match=match):
            GeoRaster(head)


def test_corrupt_block_is_one_error_at_read_time(tmp_path):
    bad = corrupt_block_tiff(tmp_path / 'bad.tif')
    with GeoRaster(bad) as r:             # uint8: nothing is read on open
        xmin, ymin, xmax, ymax = r.bounds
        top = r.render_satellite(xmin, ymax - 40, xmin + 40, ymax, 32)   # rows above the block
        assert top.std() > 10
        with pytest.raises(ImageryError, match=r'bad\.tif.*Y offset 12.*truncated or corrupt'):
            r.render_satellite(xmin, ymin, xmax, ymax, 64)


def test_truncated_uint16_fails_on_its_statistics_read(tmp_path, monkeypatch):
    # With the block-table check out of the way, the open-time statistics read hits the cut.
    monkeypatch.setattr(GeoRaster, '_check_blocks', staticmethod(lambda *a: None))
    cut = truncated_copy(SPACENET, tmp_path / 'cut.tif')
    with pytest.raises(ImageryError, match=r'cut\.tif: reading the pixel statistics failed'):
        GeoRaster(cut)


def _four_band(path: Path, interp) -> None:
    data = np.stack([np.full((40, 40), v, np.uint8) for v in (10, 60, 110, 160)])
    with rasterio.open(path, 'w', driver='GTiff', width=40, height=40, count=4, dtype='uint8',
                       crs='EPSG:32616', transform=from_origin(733601.0, 3725139.0, 2.0, 2.0)
                       ) as ds:
        ds.write(data)
        ds.colorinterp = interp


def test_band_choice_and_refusal(tmp_path):
    path = tmp_path / 'bgrn.tif'
    undefined = [ColorInterp.undefined] * 4
    _four_band(path, [ColorInterp.gray] + undefined[1:])
    with GeoRaster(path) as r:           # 4 bands, no RGB tags: today's default, bands 1-3
        assert r.bands == (1, 2, 3)
        assert r.band_summary() == 'bands 1, 2, 3 (gray, undefined, undefined) of 4 ' \
            '(gray, undefined, undefined, undefined)'
        np.testing.assert_array_equal(r.render_satellite(*r.bounds, 8)[4, 4], [10, 60, 110])
    with GeoRaster(path, bands=(3, 2, 1)) as r:       # BGR+NIR multispectral read as RGB
        np.testing.assert_array_equal(r.render_satellite(*r.bounds, 8)[4, 4], [110, 60, 10])
        assert r.describe()['band_interp'] == ['undefined', 'undefined', 'gray']
    with GeoRaster(path, bands=(4,)) as r:            # one band as gray
        assert r.bands == (4, 4, 4)
        np.testing.assert_array_equal(r.render_satellite(*r.bounds, 8)[4, 4], [160] * 3)
        assert r.band_summary().startswith('band 4 (undefined) as gray, of 4')
    for bad in ((5, 1, 1), (1, 2), (0, 1, 2)):
        with pytest.raises(ImageryError, match=r'bgrn\.tif has 4 band\(s\) \(gray, undefined'):
            GeoRaster(path, bands=bad)
    _four_band(path, [ColorInterp.blue, ColorInterp.green, ColorInterp.red, undefined[0]])
    with GeoRaster(path) as r:           # tagged colours are honoured
        assert r.bands == (3, 2, 1)


def test_far_origin_is_refused(tmp_path):
    with GeoRaster(SPACENET) as r:
        lat0, lon0 = r.geo_origin
        assert r.distortion < 1e-8
    with pytest.raises(ImageryError, match=r'origin \(0\.0, 0\.0\) is 9497 km .* 92 % out of '
                                           r'scale \(limit 0\.1 %\).*within 285 km'):
        GeoRaster(SPACENET, origin=(0.0, 0.0))
    near = (lat0 + 2.0, lon0)            # 222 km north: 1 - cos(222/6371) = 6e-4
    with GeoRaster(SPACENET, origin=near) as r:
        assert r.distortion == pytest.approx(1 - np.cos(np.radians(2.0)), rel=0.01)
    with pytest.raises(ImageryError, match=r'limit 0\.01 %'):
        GeoRaster(SPACENET, origin=near, max_distortion=1e-4)
    with pytest.raises(ImageryError, match='out of scale'):
        GeoRaster(SPACENET, origin=(-lat0, lon0 + 180.0))   # the antipode: not even visible


def test_mosaic_of_two_halves_reads_like_the_whole(tmp_path):
    halves = spacenet_halves(tmp_path)
    with GeoRaster(SPACENET) as whole, GeoRaster(halves) as mosaic:
        assert mosaic.bounds == whole.bounds and mosaic.geo_origin == whole.geo_origin
        assert mosaic.stretch == whole.stretch and mosaic.native_mpp == whole.native_mpp
        for win in ((-50.0, -60.0, 50.0, 40.0), (-230.0, -230.0, -150.0, -150.0)):
            a, am = whole.render_satellite(*win, 96, with_mask=True)
            b, bm = mosaic.render_satellite(*win, 96, with_mask=True)
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(am, bm)
        desc = mosaic.describe()
        assert desc['type'] == 'geotiff_mosaic' and len(desc['paths']) == 2
    # The same mosaic as a .vrt file on disk opens as one raster.
    vrt = tmp_path / 'city.vrt'
    vrt.write_text(mosaic_vrt(halves))
    with GeoRaster(vrt) as r, GeoRaster(SPACENET) as whole:
        np.testing.assert_array_equal(r.render_satellite(-30, -30, 30, 30, 64),
                                      whole.render_satellite(-30, -30, 30, 30, 64))


def test_mosaic_gap_is_no_imagery(tmp_path):
    west, east = spacenet_halves(tmp_path)
    with rasterio.open(east) as ds:       # move the east half 100 m further east: a gap
        prof = ds.profile | {'transform': ds.transform * ds.transform.translation(200, 0),
                             'nodata': None}      # no nodata: only the VRT's mask marks the gap
        with rasterio.open(tmp_path / 'far_east.tif', 'w', **prof) as out:
            out.write(ds.read())
    with GeoRaster([west, tmp_path / 'far_east.tif']) as r:
        # 430 px west, a 200 px gap, 470 px east: columns 0-25, 25-37 and 37-64 of 64.
        img, mask = r.render_satellite(*r.bounds, 64, with_mask=True)
        assert mask[:, 2:23].mean() > 0.95 and mask[:, 40:62].mean() > 0.95
        assert not mask[:, 27:35].any() and img[:, 27:35].max() == 0


def test_mosaic_refusals(tmp_path):
    west, east = spacenet_halves(tmp_path)
    with rasterio.open(east) as ds:
        prof = ds.profile
        data = ds.read()
    with rasterio.open(tmp_path / 'other_crs.tif', 'w', **(prof | {'crs': 'EPSG:32617'})) as o:
        o.write(data)
    with pytest.raises(ImageryError, match=r'other_crs\.tif is in EPSG:32617 but .*west\.tif in '
                                           r'EPSG:32616.*rio warp'):
        GeoRaster([west, tmp_path / 'other_crs.tif'])
    with rasterio.open(tmp_path / 'bytes.tif', 'w', **(prof | {'dtype': 'uint8'})) as o:
        o.write(np.clip(data, 0, 255).astype(np.uint8))
    with pytest.raises(ImageryError, match='same bands'):
        GeoRaster([west, tmp_path / 'bytes.tif'])
    coarse = prof | {'transform': prof['transform'] * prof['transform'].scale(2.0)}
    with rasterio.open(tmp_path / 'coarse.tif', 'w', **coarse) as o:
        o.write(data)
    with pytest.raises(ImageryError, match='one pixel size'):
        GeoRaster([west, tmp_path / 'coarse.tif'])
    with pytest.raises(ImageryError, match='does not exist'):
        GeoRaster([west, tmp_path / 'missing.tif'])
    cut = truncated_copy(east, tmp_path / 'cut.tif')
    with pytest.raises(ImageryError, match=r'cut\.tif is truncated'):
        GeoRaster([west, cut])
