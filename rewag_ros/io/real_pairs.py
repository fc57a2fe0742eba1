"""
Import real cross-view pairs (CVUSA, Dayton) into the VIGOR layout (`rewag pairs import`).

Real pairs have no GPS; the only geometry is "the camera is at the centre of its aerial image".
Every pair becomes one panorama and one satellite tile of a single city (``CVUSA`` / ``Dayton``)
with a zero pixel offset; the tile is its own positive and its three "semi-positives" (a VIGOR
split line needs four), so the gallery is the set of aerial images. File names carry the pair's
index as a stand-in latitude (``satellite_<index>.00000000_0.00000000.png``): not coordinates.

* ``cvusa``: ``SRC/ground/<id>.(jpg|png)`` are bands of a 2:1 equirectangular panorama (north at
  the centre column, bearing growing to the right) padded here with their edge rows to 2:1, so
  that the horizon lies on the panorama's centre row. CVUSA's bands were not cut around the
  horizon: it lies `CVUSA_HORIZON_DEG` below a band's centre row (20 of 1,232 px: the roads'
  vanishing points; HC-Net completes the panoramas with a 20-pixel shift the same way), so a
  band gets that many fewer rows above it than below (``horizon_deg``; 0: centred).
  ``SRC/aerial/<id>.(jpg|png)`` are square, north-up, camera at the centre.
* ``dayton``: ``SRC/<pano id>.x<col>.y<row>.a<angle>[.a2g].<ext>``, each one 4:1 strip of four
  square panels: ``[street, aerial, seg, seg]``, or ``[aerial, street, seg, seg]`` for the
  ``.a2g`` files. The aerial is rotated so that the camera's viewing direction points up; it is
  kept as is (its "north" is the viewing direction), and the ~90 deg perspective street image is
  projected into an otherwise black 2:1 panorama at bearing 0. ``rewag_dataset.yaml`` records
  ``perspective: {Dayton: 0.0}`` so evaluation uses that bearing instead of its ``--headings``.

The output is written to a temporary sibling directory and renamed into place at the end, so a
failed import (one-line `DataError` naming the file) leaves nothing behind.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import cv2
import numpy as np

from rewag_ros.base.errors import DataError
from rewag_ros.io.image_file import read_rgb, write_rgb
from rewag_ros.io.staged_dir import staged_dir
from rewag_ros.io.vigor import (
    DatasetInfo,
    PairLabel,
    pano_name,
    satellite_name,
    write_split,
)

SPLIT = 'same_area_balanced_test.txt'
IMAGE_EXT = ('.jpg', '.jpeg', '.png')
# Default metres per aerial pixel when the data does not say (see the data README).
DEFAULT_MPP = {'cvusa': 0.25, 'dayton': 0.47}
CITY = {'cvusa': 'CVUSA', 'dayton': 'Dayton'}
DAYTON_HFOV_DEG = 90.0
CVUSA_HORIZON_DEG = 20 * 360 / 1232   # 5.84: CVUSA's horizon below its bands' centre row
_DAYTON_RE = re.compile(r'^(?P<id>.+)\.x(?P<x>-?\d+)\.y(?P<y>-?\d+)\.a(?P<a>-?\d+)'
                        r'(?P<a2g>\.a2g)?\.(?:jpg|jpeg|png)$', re.IGNORECASE)


def pad_band_to_panorama(band: np.ndarray, path: Path,
                         horizon_deg: float = 0.0) -> np.ndarray:
    """
    Pad a band ``(h, W, 3)`` of a 2:1 panorama to ``(W/2, W, 3)``, the horizon on its centre row.

    ``horizon_deg``: how far below the band's centre row its horizon lies (degrees; the
    panorama has ``W / 360`` rows per degree).
    """
    h, w = band.shape[:2]
    if w % 2 or h > w // 2:
        raise DataError(f'{path}: a CVUSA ground image must be a horizontal band of a 2:1 '
                        f'panorama (height <= width/2, even width); got {w}x{h}')
    top = (w // 2 - h) // 2 - round(horizon_deg * w / 360.0)
    if not 0 <= top <= w // 2 - h:
        raise DataError(f'{path}: a horizon {horizon_deg} deg below the centre of a {h}-row '
                        f'band leaves it outside its {w}x{w // 2} panorama')
    return cv2.copyMakeBorder(band, top, w // 2 - h - top, 0, 0, cv2.BORDER_REPLICATE)


def perspective_to_panorama(image: np.ndarray, hfov_deg: float, bearing_deg: float = 0.0,
                            pano_w: int | None = None) -> np.ndarray:
    """
    Project a pinhole image ``(h, w, 3)`` (horizon on its centre row) into a 2:1 panorama.

    The panorama is ``(pano_w/2, pano_w, 3)``, black outside the view; default width: the one
    that keeps the image's horizontal resolution (``w * 360 / hfov``, rounded to even).
    """
    h, w = image.shape[:2]
    if pano_w is None:
        pano_w = 2 * round(w * 360.0 / hfov_deg / 2)
    ph = pano_w // 2
    f = w / 2.0 / math.tan(math.radians(hfov_deg) / 2.0)
    cols = np.arange(pano_w) + 0.5
    rows = np.arange(ph) + 0.5
    bearing = np.radians(360.0 * cols / pano_w - 180.0 - bearing_deg)      # rel. to the view
    elev = (0.5 - rows / ph) * math.pi
    b, e = np.meshgrid(bearing, elev)
    x, y, z = np.sin(b) * np.cos(e), -np.sin(e), np.cos(b) * np.cos(e)
    with np.errstate(divide='ignore', invalid='ignore'):
        u = np.where(z > 1e-6, f * x / z + w / 2.0 - 0.5, -1e6)
        v = np.where(z > 1e-6, f * y / z + h / 2.0 - 0.5, -1e6)
    return cv2.remap(image, u.astype(np.float32), v.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _images(folder: Path) -> dict[str, Path]:
    if not folder.is_dir():
        raise DataError(f'{folder} does not exist (expected a folder of images)')
    return {p.stem: p for p in sorted(folder.iterdir()) if p.suffix.lower() in IMAGE_EXT}


def _cvusa_pairs(src: Path, horizon_deg: float):
    """Yield ``(id, panorama, aerial)`` of a CVUSA folder (``ground/`` + ``aerial/``)."""
    ground, aerial = _images(src / 'ground'), _images(src / 'aerial')
    if not ground:
        raise DataError(f'{src / "ground"} holds no .jpg/.png images')
    for stem in sorted(set(aerial) - set(ground)):
        raise DataError(f'{aerial[stem]} has no partner ground image in {src / "ground"}')
    for stem, gpath in ground.items():
        if stem not in aerial:
            raise DataError(f'{gpath} has no partner aerial image {src / "aerial" / stem}.jpg')
        pano = pad_band_to_panorama(read_rgb(gpath), gpath, horizon_deg)
        yield stem, pano, read_rgb(aerial[stem])


def _dayton_pairs(src: Path, horizon_deg: float):
    """Yield ``(id, panorama, aerial)`` of a folder of Dayton 4-panel strips."""
    if not src.is_dir():
        raise DataError(f'{src} does not exist (expected a folder of Dayton strips)')
    files = [p for p in sorted(src.iterdir()) if p.suffix.lower() in IMAGE_EXT]
    if not files:
        raise DataError(f'{src} holds no .jpg/.png Dayton strips')
    for path in files:
        m = _DAYTON_RE.match(path.name)
        if not m:
            raise DataError(f'{path}: not a Dayton strip name '
                            f'"<pano id>.x<col>.y<row>.a<angle>[.a2g].<ext>"')
        strip = read_rgb(path)
        h, w = strip.shape[:2]
        if w != 4 * h:
            raise DataError(f'{path}: a Dayton strip must be 4 square panels side by side '
                            f'(width = 4 x height); got {w}x{h}')
        panels = [strip[:, i * h:(i + 1) * h] for i in range(2)]
        street, aerial = panels[::-1] if m['a2g'] else panels
        pano = perspective_to_panorama(np.ascontiguousarray(street), DAYTON_HFOV_DEG)
        stem = path.name[:m.end('a')].replace(',', '_').replace(' ', '_')
        yield stem, pano, np.ascontiguousarray(aerial)


READERS = {'cvusa': _cvusa_pairs, 'dayton': _dayton_pairs}


def import_pairs(fmt: str, src: str | Path, out: str | Path,
                 aerial_mpp: float | None = None, horizon_deg: float | None = None) -> Path:
    """
    Convert real pairs of format ``fmt`` in ``src`` to a VIGOR-layout root ``out``.

    ``aerial_mpp`` (metres per aerial pixel) defaults to `DEFAULT_MPP`; ``horizon_deg`` (a
    CVUSA band's horizon below its centre row) to `CVUSA_HORIZON_DEG`. Returns ``out``.
    Refuses an existing non-empty ``out``; writes atomically (see the module docstring).
    """
    if fmt not in READERS:
        raise DataError(f'unknown pair format {fmt!r}; valid: {sorted(READERS)}')
    src, out = Path(src), Path(out)
    mpp = DEFAULT_MPP[fmt] if aerial_mpp is None else float(aerial_mpp)
    if not mpp > 0:
        raise DataError(f'--aerial-mpp must be positive, got {mpp}')
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DataError(f'{out} already exists and is not empty; remove it or choose another '
                        f'--out')
    city = CITY[fmt]
    with staged_dir(out) as tmp:
        (tmp / city / 'panorama').mkdir(parents=True)
        (tmp / city / 'satellite').mkdir()
        labels, sats, side = [], [], None
        horizon = CVUSA_HORIZON_DEG if horizon_deg is None else float(horizon_deg)
        for i, (stem, pano, aerial) in enumerate(READERS[fmt](src, horizon)):
            if aerial.shape[0] != aerial.shape[1]:
                raise DataError(f'aerial image of {stem} in {src} is not square '
                                f'({aerial.shape[1]}x{aerial.shape[0]})')
            if side is not None and aerial.shape[0] != side:
                raise DataError(f'aerial image of {stem} in {src} is {aerial.shape[0]} px, '
                                f'the others {side} px (one resolution per import)')
            side = aerial.shape[0]
            pname, sname = pano_name(stem, float(i), 0.0), satellite_name(float(i), 0.0)
            write_rgb(tmp / city / 'panorama' / pname, pano, 'panorama')
            write_rgb(tmp / city / 'satellite' / sname, aerial, 'satellite tile')
            labels.append(PairLabel(pname, (sname,) * 4, np.zeros((4, 2))))
            sats.append(sname)
        write_split(tmp / 'splits' / city / SPLIT, labels)
        (tmp / 'splits' / city / 'satellite_list.txt').write_text(''.join(s + '\n' for s in sats))
        extra = {'format': fmt, 'coordinates': 'none (file names carry the pair index)'}
        if fmt == 'cvusa':
            extra['horizon_below_band_centre_deg'] = horizon
        if fmt == 'dayton':
            extra['perspective'] = {city: 0.0}
        DatasetInfo({city: mpp}, {city: int(side)}, f'real:{fmt}').write(tmp, extra)
    return out


def perspective_bearings(root: str | Path) -> dict[str, float]:
    """``{City: bearing}`` of the perspective-only cities of a data root (usually ``{}``)."""
    import yaml
    path = Path(root) / 'rewag_dataset.yaml'
    if not path.is_file():
        return {}
    data = yaml.safe_load(path.read_text()) or {}
    try:
        return {str(c): float(b) for c, b in (data.get('perspective') or {}).items()}
    except (AttributeError, TypeError, ValueError) as exc:
        raise DataError(f'{path}: perspective must map City -> bearing degrees: {exc}') from exc
