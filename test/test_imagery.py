"""GeoTIFF reading: real SpaceNet raster, CRS handling, band layouts, windows off the edge."""

from pathlib import Path

import numpy as np
import pytest
import rasterio
from rasterio.enums import ColorInterp
from rasterio.transform import from_origin
from rasterio.warp import Resampling, calculate_default_transform, reproject

from rewag_ros.base.errors import ImageryError
from rewag_ros.base.geodesy import LocalTangentPlane
from rewag_ros.io.imagery import GeoRaster, local_frame_proj4

SPACENET = Path(__file__).resolve().parents[2] / 'shared' / 'data' / \
    'spacenet_atlanta_pan_0p5m.tif'
if not SPACENET.is_file():
    SPACENET = Path('/work/shared/data/spacenet_atlanta_pan_0p5m.tif')


def test_spacenet_metadata_and_tile():
    with GeoRaster(SPACENET) as r:
        assert r.src_crs.to_epsg() == 32616
        lat0, lon0 = r.geo_origin
        assert lat0 == pytest.approx(33.638, abs=0.01) and lon0 == pytest.approx(-84.479, abs=0.01)
        assert r.native_mpp == pytest.approx(0.5, rel=0.01)
        xmin, ymin, xmax, ymax = r.bounds
        # 900 px * 0.5 m = 450 m, centred on the origin, minus a little for grid convergence.
        assert 430 < xmax - xmin <= 450 and 430 < ymax - ymin <= 450
        assert abs(xmin + xmax) < 2 and abs(ymin + ymax) < 2
        assert r.stretch is not None  # uint16 panchromatic is stretched to 8 bit
        img, mask = r.render_satellite(xmin, ymin, xmin + 60, ymin + 60, 128, with_mask=True)
        assert img.shape == (128, 128, 3) and img.dtype == np.uint8
        assert mask.all()
        np.testing.assert_array_equal(img[..., 0], img[..., 1])  # 1 band -> gray RGB
        assert 20 < img.mean() < 235 and img.std() > 10
        # A window hanging off the west edge: the outside part is black and masked.
        img, mask = r.render_satellite(xmin - 60, ymin, xmin, ymin + 60, 64, with_mask=True)
        assert mask[:, :20].sum() == 0 and img[:, :20].max() == 0
        assert r.describe()['src_crs'] == 'EPSG:32616'


def test_local_frame_matches_exact_enu():
    from pyproj import Transformer
    lat0, lon0 = 33.6384, -84.4789
    to_geo = Transformer.from_crs(local_frame_proj4(lat0, lon0), 'EPSG:4326', always_xy=True)
    ltp = LocalTangentPlane(lat0, lon0)
    x = np.array([5000.0, -3500.0, 0.0, 3535.0, 15000.0])
    y = np.array([0.0, 3500.0, -5000.0, 3535.0, -15000.0])
    lon, lat = to_geo.transform(x, y)
    e, n, _ = ltp.to_enu(lat, lon, 0.0)
    assert np.max(np.hypot(e - x, n - y)) < 1e-6


def _reprojected(tmp_path: Path, dst_crs: str) -> Path:
    out = tmp_path / f'spacenet_{dst_crs.replace(":", "_")}.tif'
    with rasterio.open(SPACENET) as src:
        tr, w, h = calculate_default_transform(src.crs, dst_crs, src.width, src.height,
                                               *src.bounds)
        prof = src.profile | {'crs': dst_crs, 'transform': tr, 'width': w, 'height': h}
        with rasterio.open(out, 'w', **prof) as dst:
            reproject(rasterio.band(src, 1), rasterio.band(dst, 1),
                      resampling=Resampling.bilinear)
    return out


@pytest.mark.parametrize('crs', ['EPSG:4326', 'EPSG:3857'])
def test_other_crs_gives_the_same_local_image(tmp_path, crs):
    with GeoRaster(SPACENET) as ref:
        origin = ref.geo_origin
        win = (-60.0, -30.0, 0.0, 30.0)
        a = ref.render_satellite(*win, 96).astype(float)
    with GeoRaster(_reprojected(tmp_path, crs), origin=origin) as other:
        assert other.src_crs.to_string() == crs
        assert other.geo_origin == origin
        b = other.render_satellite(*win, 96).astype(float)
    corr = np.corrcoef(a[..., 0].ravel(), b[..., 0].ravel())[0, 1]
    assert corr > 0.9, corr
    # A 2 m shift would destroy the correlation: check the registration is that good.
    shifted = np.corrcoef(a[:, 4:, 0].ravel(), b[:, :-4, 0].ravel())[0, 1]
    assert shifted < corr - 0.1


def _write_rgb(path: Path, count: int, alpha: bool = False) -> None:
    h = w = 40
    data = np.zeros((count, h, w), np.uint8)
    data[0, :, :20] = 200  # west half red
    data[2, :, 20:] = 150  # east half blue
    data[1] = 30
    if count == 4:
        data[3] = 255 if alpha else 77
        if alpha:
            data[3, 20:, :] = 0  # south half transparent
    prof = {'driver': 'GTiff', 'width': w, 'height': h, 'count': count, 'dtype': 'uint8',
            'crs': 'EPSG:3857', 'transform': from_origin(-9.4e6, 3.98e6, 2.0, 2.0)}
    with rasterio.open(path, 'w', **prof) as ds:
        ds.write(data)
        interp = [ColorInterp.red, ColorInterp.green, ColorInterp.blue]
        if count == 4:
            interp.append(ColorInterp.alpha if alpha else ColorInterp.undefined)
        ds.colorinterp = interp


@pytest.mark.parametrize('count,alpha', [(3, False), (4, False), (4, True)])
def test_rgb_and_rgba_bands(tmp_path, count, alpha):
    path = tmp_path / 'rgb.tif'
    _write_rgb(path, count, alpha)
    with GeoRaster(path) as r:
        assert r.stretch is None and r.bands == (1, 2, 3)
        xmin, ymin, xmax, ymax = r.bounds
        cx, cy = (xmin + xmax) / 2, (ymin + ymax) / 2
        img, mask = r.render_satellite(xmin, cy, cx, ymax, 16, with_mask=True)  # NW quarter
        np.testing.assert_allclose(img[4:12, 4:12].mean((0, 1)), [200, 30, 0], atol=3)
        img, mask = r.render_satellite(cx, ymin, xmax, cy, 16, with_mask=True)  # SE quarter
        if alpha:
            assert not mask.any() and img.max() == 0
        else:
            assert mask.all()
            np.testing.assert_allclose(img[4:12, 4:12].mean((0, 1)), [0, 30, 150], atol=3)


def test_bad_files(tmp_path):
    with pytest.raises(ImageryError, match='does not exist'):
        GeoRaster(tmp_path / 'missing.tif')
    (tmp_path / 'junk.tif').write_bytes(b'not a tiff')
    with pytest.raises(ImageryError):
        GeoRaster(tmp_path / 'junk.tif')
    with rasterio.open(tmp_path / 'nocrs.tif', 'w', driver='GTiff', width=4, height=4, count=1,
                       dtype='uint8') as ds:
        ds.write(np.zeros((1, 4, 4), np.uint8))
    with pytest.raises(ImageryError, match='no CRS'):
        GeoRaster(tmp_path / 'nocrs.tif')
