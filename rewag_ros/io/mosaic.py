"""
A mosaic of several GeoTIFFs as one raster: a GDAL VRT document placing each file on one grid.

A city's imagery often comes as many GeoTIFF tiles. `mosaic_vrt` checks that they can share
one pixel grid (same CRS, band count, data type and pixel size, north-up) and returns the XML
of a VRT (GDAL's virtual raster, the format ``gdalbuildvrt`` writes) that rasterio opens like a
single file: reads stay windowed, so the mosaic costs no memory. Each file's pixels are placed
at their georeferenced offset; where files overlap the later one wins, except on its nodata
pixels. The VRT's mask band is the union of the files' masks (nodata / alpha), so gaps between
files read as "no imagery" rather than black pixels.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import escape

from rewag_ros.base.errors import ImageryError

_GDAL_TYPES = {'uint8': 'Byte', 'int8': 'Int8', 'uint16': 'UInt16', 'int16': 'Int16',
               'uint32': 'UInt32', 'int32': 'Int32', 'float32': 'Float32',
               'float64': 'Float64'}
_RES_TOL = 1e-6   # relative pixel-size difference still treated as the same grid


def _inspect(path: Path) -> dict:
    import rasterio
    if not path.is_file():
        raise ImageryError(f'imagery file {path} does not exist')
    try:
        with rasterio.open(path) as ds:
            t = ds.transform
            return {'path': path.resolve(), 'crs': ds.crs, 'count': ds.count,
                    'dtype': ds.dtypes[0], 'nodata': ds.nodata, 'width': ds.width,
                    'height': ds.height, 'transform': t,
                    'colorinterp': [c.name for c in ds.colorinterp]}
    except rasterio.errors.RasterioIOError as exc:
        raise ImageryError(f'cannot read {path} as a raster: {exc}') from exc


def _check_same_grid(first: dict, info: dict) -> None:
    path, ref = info['path'], first['path']
    if info['crs'] is None or info['crs'] != first['crs']:
        want = first['crs'].to_string() if first['crs'] else None
        raise ImageryError(
            f'{path} is in {info["crs"].to_string() if info["crs"] else "no CRS"} but {ref} '
            f'in {want}: a mosaic needs one CRS; reproject it first '
            f'(rio warp {path.name} out.tif --dst-crs {want})')
    if (info['count'], info['dtype']) != (first['count'], first['dtype']):
        raise ImageryError(f'{path} has {info["count"]} {info["dtype"]} bands but {ref} '
                           f'{first["count"]} {first["dtype"]}: mosaic files must have the '
                           'same bands')
    t, t0 = info['transform'], first['transform']
    if t.b != 0 or t.d != 0 or t.e >= 0:
        raise ImageryError(f'{path} is rotated or not north-up: a mosaic needs north-up '
                           'files (rio warp it first)')
    if abs(t.a - t0.a) > _RES_TOL * abs(t0.a) or abs(t.e - t0.e) > _RES_TOL * abs(t0.e):
        raise ImageryError(f'{path} has {t.a:g} x {-t.e:g} pixels but {ref} {t0.a:g} x '
                           f'{-t0.e:g}: a mosaic needs one pixel size (rio warp --res)')


def _source(kind: str, info: dict, band: str, dst: tuple, nodata) -> str:
    w, h = info['width'], info['height']
    nd = '' if nodata is None else f'<NODATA>{nodata!r}</NODATA>'
    return (f'<{kind}><SourceFilename relativeToVRT="0">{escape(str(info["path"]))}'
            f'</SourceFilename><SourceBand>{band}</SourceBand>'
            f'<SrcRect xOff="0" yOff="0" xSize="{w}" ySize="{h}"/>'
            f'<DstRect xOff="{dst[0]!r}" yOff="{dst[1]!r}" xSize="{w}" ySize="{h}"/>'
            f'{nd}</{kind}>')


def mosaic_vrt(paths: list[str | Path]) -> str:
    """Return the XML of a VRT mosaicking GeoTIFFs ``paths``; `ImageryError` if they differ."""
    infos = [_inspect(Path(p)) for p in paths]
    if not infos:
        raise ImageryError('no imagery files given')
    first = infos[0]
    if first['crs'] is None:
        raise ImageryError(f'{first["path"]} has no CRS: georeference it first (gdal_edit '
                           '-a_srs)')
    for info in infos[1:]:
        _check_same_grid(first, info)
    if first['dtype'] not in _GDAL_TYPES:
        raise ImageryError(f'{first["path"]}: data type {first["dtype"]} cannot be mosaicked')
    t0 = first['transform']
    left = min(i['transform'].c for i in infos)
    top = max(i['transform'].f for i in infos)
    right = max(i['transform'].c + i['width'] * t0.a for i in infos)
    bottom = min(i['transform'].f + i['height'] * t0.e for i in infos)
    width = round((right - left) / t0.a)
    height = round((bottom - top) / t0.e)
    dst = [((i['transform'].c - left) / t0.a, (i['transform'].f - top) / t0.e) for i in infos]
    bands = []
    for b in range(1, first['count'] + 1):
        srcs = ''.join(_source('ComplexSource', i, str(b), d, i['nodata'])
                       for i, d in zip(infos, dst))
        interp = first['colorinterp'][b - 1].capitalize()
        bands.append(f'<VRTRasterBand dataType="{_GDAL_TYPES[first["dtype"]]}" band="{b}">'
                     f'<ColorInterp>{interp}</ColorInterp>{srcs}</VRTRasterBand>')
    masks = ''.join(_source('ComplexSource', i, 'mask,1', d, 0) for i, d in zip(infos, dst))
    return (f'<VRTDataset rasterXSize="{width}" rasterYSize="{height}">'
            f'<SRS>{escape(first["crs"].to_wkt())}</SRS>'
            f'<GeoTransform>{left!r}, {t0.a!r}, 0.0, {top!r}, 0.0, {t0.e!r}</GeoTransform>'
            f'{"".join(bands)}<MaskBand><VRTRasterBand dataType="Byte">{masks}'
            '</VRTRasterBand></MaskBand></VRTDataset>')
