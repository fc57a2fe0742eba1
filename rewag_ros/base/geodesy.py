"""WGS84 <-> local tangent plane (ENU) conversion, exact, through pyproj's geocentric pipeline."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from pyproj import CRS, Transformer

from rewag_ros.base.errors import GeometryError

WGS84_GEODETIC = 'EPSG:4979'  # lat, lon, ellipsoidal height


@dataclass(frozen=True)
class LocalTangentPlane:
    """ENU frame tangent to the WGS84 ellipsoid at a geodetic origin (degrees, metres)."""

    lat0: float
    lon0: float
    h0: float = 0.0

    def __post_init__(self):
        if not (-90.0 <= self.lat0 <= 90.0 and -180.0 <= self.lon0 <= 180.0):
            raise GeometryError(f'origin ({self.lat0}, {self.lon0}) is not a valid lat/lon')

    @cached_property
    def _fwd(self) -> Transformer:
        # cart converts to ECEF, topocentric rotates/translates into ENU at the origin.
        pipeline = ('+proj=pipeline +step +proj=axisswap +order=2,1 '
                    '+step +proj=unitconvert +xy_in=deg +xy_out=rad '
                    '+step +proj=cart +ellps=WGS84 '
                    f'+step +proj=topocentric +ellps=WGS84 +lat_0={self.lat0} '
                    f'+lon_0={self.lon0} +h_0={self.h0}')
        return Transformer.from_pipeline(pipeline)

    def to_enu(self, lat, lon, h=0.0):
        """Geodetic (deg, deg, m) -> (east, north, up) metres; array-broadcasting."""
        lat, lon, h = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (lat, lon, h)))
        e, n, u = self._fwd.transform(lat, lon, h)
        return np.asarray(e), np.asarray(n), np.asarray(u)

    def to_geodetic(self, e, n, u=0.0):
        """(east, north, up) metres -> geodetic (lat, lon, h) in degrees and metres."""
        e, n, u = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (e, n, u)))
        lat, lon, h = self._fwd.transform(e, n, u, direction='INVERSE')
        return np.asarray(lat), np.asarray(lon), np.asarray(h)


def utm_crs_for(lat: float, lon: float) -> CRS:
    """Return the WGS84 UTM zone CRS containing (lat, lon), for metric rasters of a local area."""
    zone = int((lon + 180.0) // 6.0) % 60 + 1
    epsg = (32600 if lat >= 0 else 32700) + zone
    return CRS.from_epsg(epsg)
