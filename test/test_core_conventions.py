"""Frames, angle conventions, geodesy and the tile grid."""

import numpy as np
import pytest

from rewag_ros.base.errors import GeometryError, ShapeError
from rewag_ros.base.frames import (
    bearing_deg_to_yaw,
    quaternion_to_yaw,
    rotation_2d,
    wrap_angle,
    yaw_to_bearing_deg,
    yaw_to_quaternion,
)
from rewag_ros.base.geodesy import LocalTangentPlane, utm_crs_for
from rewag_ros.maps.tile_grid import TileGrid


@pytest.mark.parametrize('bearing, yaw', [(0.0, np.pi / 2), (90.0, 0.0), (180.0, -np.pi / 2),
                                          (270.0, -np.pi), (45.0, np.pi / 4)])
def test_bearing_to_yaw_rep103(bearing, yaw):
    """North-up clockwise bearings map to ENU counter-clockwise yaw from east."""
    assert wrap_angle(bearing_deg_to_yaw(bearing) - yaw) == pytest.approx(0.0, abs=1e-12)
    assert yaw_to_bearing_deg(yaw) == pytest.approx(bearing % 360.0)


def test_declination_east_positive():
    """A magnetic bearing of 0 with 10 deg east declination points 10 deg east of true north."""
    yaw = bearing_deg_to_yaw(0.0, declination_rad=np.deg2rad(10.0))
    assert yaw == pytest.approx(np.deg2rad(80.0))
    assert yaw_to_bearing_deg(yaw, declination_rad=np.deg2rad(10.0)) == pytest.approx(0.0)


def test_wrap_and_quaternion_round_trip():
    """Yaw survives quaternion conversion; wrap lands in [-pi, pi)."""
    yaws = np.linspace(-7, 7, 57)
    q = yaw_to_quaternion(yaws)
    back = quaternion_to_yaw(q[:, 0], q[:, 1], q[:, 2], q[:, 3])
    assert np.allclose(wrap_angle(back - yaws), 0.0, atol=1e-12)
    w = wrap_angle(yaws)
    assert np.all((w >= -np.pi) & (w < np.pi))
    r = rotation_2d(np.pi / 2)
    assert np.allclose(r @ [1.0, 0.0], [0.0, 1.0])


def test_ltp_known_values():
    """ENU of nearby points matches hand-computed WGS84 arc lengths; round trip is exact."""
    ltp = LocalTangentPlane(60.17, 24.94, 0.0)
    e, n, u = ltp.to_enu(60.17, 24.94, 0.0)
    assert abs(e) < 1e-6 and abs(n) < 1e-6 and abs(u) < 1e-6
    # One arc-minute of latitude at 60.17 N: meridian radius M = a(1-e2)/(1-e2 sin^2)^1.5.
    a, e2 = 6378137.0, 6.69437999014e-3
    phi = np.deg2rad(60.17)
    m = a * (1 - e2) / (1 - e2 * np.sin(phi) ** 2) ** 1.5
    nrad = a / np.sqrt(1 - e2 * np.sin(phi) ** 2)
    e, n, u = ltp.to_enu(60.17 + 1 / 60, 24.94, 0.0)
    assert n == pytest.approx(m * np.deg2rad(1 / 60), rel=1e-4) and abs(e) < 1e-6
    e, n, u = ltp.to_enu(60.17, 24.94 + 1 / 60, 0.0)
    assert e == pytest.approx(nrad * np.cos(phi) * np.deg2rad(1 / 60), rel=1e-4)
    assert u < 0  # the tangent plane lies above the curved ellipsoid away from its origin
    lat, lon, h = ltp.to_geodetic([1234.5, -300.0], [-987.6, 4000.0], [2.0, 0.0])
    e2_, n2_, _ = ltp.to_enu(lat, lon, h)
    assert np.allclose(e2_, [1234.5, -300.0], atol=1e-6)
    assert np.allclose(n2_, [-987.6, 4000.0], atol=1e-6)


def test_ltp_rejects_bad_origin():
    """Invalid lat/lon origins raise a GeometryError."""
    with pytest.raises(GeometryError):
        LocalTangentPlane(95.0, 0.0)


def test_utm_zone():
    """The UTM zone of Atlanta is 16N and of Helsinki 35N."""
    assert utm_crs_for(33.75, -84.39).to_epsg() == 32616
    assert utm_crs_for(60.17, 24.94).to_epsg() == 32635


def test_tile_grid_index_and_offsets():
    """Index <-> metric coordinates, offsets from the tile centre, bounds, off-grid."""
    g = TileGrid(60.0, nx=4, ny=3, x0=-120.0, y0=-90.0)
    assert g.bounds == (-120.0, -90.0, 120.0, 90.0)
    assert g.num_tiles == 12 and g.shape == (3, 4)
    pts = np.array([[-119.0, -89.0], [0.0, 0.0], [119.9, 89.9], [200.0, 0.0], [-121.0, 0.0]])
    assert g.flat_index(pts).tolist() == [0, 6, 11, -1, -1]
    assert g.contains(pts).tolist() == [True, True, True, False, False]
    centers = g.center_of_flat([0, 6, 11])
    assert np.allclose(centers, [[-90.0, -60.0], [30.0, 0.0], [90.0, 60.0]])
    off = g.offset_from_center(pts[:3])
    assert np.allclose(off, [[-29.0, -29.0], [-30.0, 0.0], [29.9, 29.9]])
    assert np.all(np.abs(g.offset_from_center(np.random.default_rng(0).uniform(
        -120, 120, (100, 2)) * [1, 0.75])) <= 30.0)
    assert np.allclose(g.tile_bounds([[1, 2]]), [[-60.0, 30.0, 0.0, 90.0]])
    with pytest.raises(ShapeError):
        g.index(np.zeros((3, 3)))
    with pytest.raises(GeometryError):
        g.ij_of_flat([12])


def test_tile_grid_covering_drops_partial_tiles():
    """A grid covering 130 x 70 m with 60 m tiles has 2 x 1 whole tiles."""
    g = TileGrid.covering(0.0, 0.0, 130.0, 70.0, 60.0)
    assert (g.nx, g.ny) == (2, 1)
    with pytest.raises(GeometryError):
        TileGrid.covering(0.0, 0.0, 50.0, 50.0, 60.0)
