"""
The VIGOR data layout, shared by the simulator's pair writer and the training loader.

Layout (real VIGOR and our synthetic pairs alike)::

    ROOT/<City>/panorama/<pano_id>,<lat>,<lon>,.jpg       north-aligned equirectangular panoramas
    ROOT/<City>/satellite/satellite_<lat>_<lon>.png      north-up satellite tiles (square)
    ROOT/splits/<City>/satellite_list.txt                one tile file name per line
    ROOT/splits/<City>/same_area_balanced_{train,test}.txt
    ROOT/rewag_dataset.yaml                              only in synthetic data (see DatasetInfo)

A split-file line is ``pano sat0 d0 d1 sat1 d0 d1 sat2 d0 d1 sat3 d0 d1``: the positive tile
first, then three semi-positives, each with the panorama's pixel offset from that tile's centre.
As read by VIGOR's own loaders, ``(d0, d1) = (-north, -east)`` in pixels: the panorama sits at
image row ``H/2 + d0`` and column ``W/2 - d1`` of the tile.

Panorama columns: north is the centre column and the bearing grows clockwise to the right, so
column ``u`` of a ``W``-wide panorama looks at bearing ``360 * (u + 0.5) / W - 180`` degrees.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

from rewag_ros.base.errors import DataError

# Metres per pixel of VIGOR's 640 px satellite tiles, per city.
VIGOR_MPP_640: dict[str, float] = {
    'NewYork': 0.113248,
    'Seattle': 0.100817,
    'SanFrancisco': 0.118141,
    'Chicago': 0.111262,
}
VIGOR_SAT_PX = 640
DATASET_INFO_FILE = 'rewag_dataset.yaml'

_PANO_RE = re.compile(r'^(?P<id>[^,]+),(?P<lat>-?[0-9.]+),(?P<lon>-?[0-9.]+),\.(?:jpg|png)$')
_SAT_RE = re.compile(r'^satellite_(?P<lat>-?[0-9.]+)_(?P<lon>-?[0-9.]+)\.(?:png|jpg)$')


def pano_name(pano_id: str, lat: float, lon: float) -> str:
    """File name of a panorama: ``'<id>,<lat>,<lon>,.jpg'`` (id must not contain commas)."""
    if ',' in pano_id or ' ' in pano_id:
        raise DataError(f'panorama id {pano_id!r} must not contain commas or spaces')
    return f'{pano_id},{lat:.8f},{lon:.8f},.jpg'


def parse_pano_name(name: str) -> tuple[str, float, float]:
    """``'<id>,<lat>,<lon>,.jpg'`` -> (id, lat, lon)."""
    m = _PANO_RE.match(Path(name).name)
    if not m:
        raise DataError(f'{name!r} is not a VIGOR panorama name "<id>,<lat>,<lon>,.jpg"')
    return m['id'], float(m['lat']), float(m['lon'])


def satellite_name(lat: float, lon: float) -> str:
    """File name of a satellite tile centred at (lat, lon)."""
    return f'satellite_{lat:.8f}_{lon:.8f}.png'


def parse_satellite_name(name: str) -> tuple[float, float]:
    """``'satellite_<lat>_<lon>.png'`` -> (lat, lon) of the tile centre."""
    m = _SAT_RE.match(Path(name).name)
    if not m:
        raise DataError(f'{name!r} is not a VIGOR satellite name "satellite_<lat>_<lon>.png"')
    return float(m['lat']), float(m['lon'])


@dataclass(frozen=True)
class PairLabel:
    """One split-file line: a panorama, its positive + 3 semi-positive tiles, pixel offsets."""

    pano: str
    sats: tuple[str, ...]
    deltas_px: np.ndarray = field(compare=False)  # (4, 2) = (-north, -east) pixels per tile

    def __post_init__(self):
        d = np.asarray(self.deltas_px, dtype=float)
        if len(self.sats) != 4 or d.shape != (4, 2):
            raise DataError(f'a VIGOR label needs 4 tiles with (4, 2) offsets, got '
                            f'{len(self.sats)} tiles and offsets {d.shape}')
        object.__setattr__(self, 'deltas_px', d)

    def to_line(self) -> str:
        """Format as one split-file line."""
        parts = [self.pano]
        for sat, (d0, d1) in zip(self.sats, self.deltas_px):
            parts += [sat, f'{d0:.4f}', f'{d1:.4f}']
        return ' '.join(parts)

    @classmethod
    def from_line(cls, line: str) -> PairLabel:
        """Parse one split-file line (13 whitespace-separated fields)."""
        fields = line.split()
        if len(fields) != 13:
            raise DataError(f'split line has {len(fields)} fields, expected 13: {line[:120]!r}')
        sats = tuple(fields[1::3])
        try:
            deltas = np.array([[float(fields[2 + 3 * i]), float(fields[3 + 3 * i])]
                               for i in range(4)])
        except ValueError as exc:
            raise DataError(f'bad pixel offset in split line {line[:120]!r}: {exc}') from exc
        return cls(fields[0], sats, deltas)


def read_split(path: str | Path) -> list[PairLabel]:
    """Read a split file; errors name the file and line."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f'split file {path} does not exist')
    labels = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            labels.append(PairLabel.from_line(line))
        except DataError as exc:
            raise DataError(f'{path}:{i}: {exc}') from exc
    return labels


def write_split(path: str | Path, labels: list[PairLabel]) -> Path:
    """Write a split file, one label per line."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(''.join(label.to_line() + '\n' for label in labels))
    return path


def offset_m_to_delta_px(east_north, mpp: float) -> np.ndarray:
    """Offsets ``(N, 2)`` (east, north) metres -> VIGOR deltas ``(N, 2)`` = (-north, -east) px."""
    en = np.asarray(east_north, dtype=float).reshape(-1, 2)
    return np.stack([-en[:, 1], -en[:, 0]], axis=1) / mpp


def delta_px_to_offset_m(delta, mpp: float) -> np.ndarray:
    """VIGOR deltas ``(N, 2)`` = (-north, -east) px -> offsets ``(N, 2)`` (east, north) metres."""
    d = np.asarray(delta, dtype=float).reshape(-1, 2)
    return np.stack([-d[:, 1], -d[:, 0]], axis=1) * mpp


def pano_bearing_of_column(u, width: int):
    """Return the bearing (deg, 0 = north, clockwise) seen by panorama column ``u``."""
    return (360.0 * (np.asarray(u, dtype=float) + 0.5) / width - 180.0) % 360.0


def pano_column_of_bearing(bearing_deg, width: int):
    """Return the fractional panorama column looking at ``bearing_deg``."""
    b = (np.asarray(bearing_deg, dtype=float) + 180.0) % 360.0
    return b / 360.0 * width - 0.5


@dataclass(frozen=True)
class DatasetInfo:
    """
    Per-city resolution and tile footprint of a VIGOR-layout data set.

    Real VIGOR has no info file: its tiles are 640 px at ``VIGOR_MPP_640``. Synthetic data writes
    ``rewag_dataset.yaml`` with ``cities: {City: {mpp: m/px, sat_px: int}}`` and ``source``.
    """

    mpp: dict[str, float]
    sat_px: dict[str, int]
    source: str = 'vigor'

    def footprint_m(self, city: str) -> float:
        """Side of a satellite tile of ``city`` in metres."""
        return self.mpp[city] * self.sat_px[city]

    @classmethod
    def read(cls, root: str | Path) -> DatasetInfo:
        """Read ``ROOT/rewag_dataset.yaml`` or fall back to real VIGOR's resolutions."""
        path = Path(root) / DATASET_INFO_FILE
        if not path.is_file():
            return cls(dict(VIGOR_MPP_640), {c: VIGOR_SAT_PX for c in VIGOR_MPP_640}, 'vigor')
        data = yaml.safe_load(path.read_text()) or {}
        try:
            cities = data['cities']
            return cls({c: float(v['mpp']) for c, v in cities.items()},
                       {c: int(v['sat_px']) for c, v in cities.items()},
                       str(data.get('source', 'synthetic')))
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(f'{path}: expected cities: {{City: {{mpp, sat_px}}}}: {exc}') from exc

    def write(self, root: str | Path, extra: dict | None = None) -> Path:
        """Write ``ROOT/rewag_dataset.yaml`` (``extra`` keys, e.g. the resolved config, added)."""
        path = Path(root) / DATASET_INFO_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        data = {'source': self.source,
                'cities': {c: {'mpp': self.mpp[c], 'sat_px': self.sat_px[c]} for c in self.mpp}}
        data.update(extra or {})
        path.write_text(yaml.safe_dump(data, sort_keys=False))
        return path
