"""The road prior from OpenStreetMap, placed in a GeoTIFF tile DB by its geodetic origin."""

from pathlib import Path

import numpy as np
import pytest

from rewag_ros.base.config import from_dict
from rewag_ros.base.errors import DatabaseError
from rewag_ros.base.geodesy import LocalTangentPlane
from rewag_ros.cli.main import main as rewag
from rewag_ros.maps.drivable import from_osm, osm_road_width_m
from rewag_ros.maps.tile_db import TileDatabase
from rewag_ros.sim.config import WorldConfig
from rewag_ros.sim.world import World

pyrosm = pytest.importorskip('pyrosm')
WEIGHTS = Path(__file__).resolve().parents[1] / 'models' / 'rewag_default.safetensors'


@pytest.fixture(scope='module')
def helsinki():
    """Import the pyrosm Helsinki extract as a simulator world (its roads are the OSM ways)."""
    pbf = pyrosm.get_data('helsinki_pbf')          # shipped with pyrosm: works offline
    world = World.create(from_dict(WorldConfig, {'kind': 'osm', 'osm_file': pbf}))
    net = world.road_network()
    a, b = net.segments()
    return pbf, world, a, b


def _in_frame(xy, src_origin, dst_origin):
    lat, lon, _ = LocalTangentPlane(*src_origin).to_geodetic(xy[:, 0], xy[:, 1])
    e, n, _ = LocalTangentPlane(*dst_origin).to_enu(lat, lon)
    return np.stack([e, n], 1)


def test_osm_roads_cover_the_world_roads_along_their_direction(helsinki):
    pbf, world, a, b = helsinki
    m, source = from_osm(pbf, world.geo_origin, world.bounds)
    assert source['type'] == 'osm' and source['ways'] > 300
    assert 0.1 < m.fraction < 0.35                   # a city centre, not everything
    mid = 0.5 * (a + b)
    angle = np.arctan2(b[:, 1] - a[:, 1], b[:, 0] - a[:, 0])
    assert m.contains(mid).all()
    along = [m.contains(p[None], h, np.radians(22.5))[0] for p, h in zip(mid, angle)]
    assert np.mean(along) > 0.99
    # The frame matters: with the origin 30 m north, half the road centres miss the roads.
    lat0, lon0 = world.geo_origin
    off, _ = from_osm(pbf, (lat0 + 30.0 / 111_000.0, lon0), world.bounds)
    assert off.contains(mid).mean() < 0.7


def test_osm_width_tags():
    assert osm_road_width_m('primary', width='7.5 m') == 7.5
    assert osm_road_width_m('primary', lanes='3') == 9.0
    assert osm_road_width_m('residential', width='narrow', lanes=None) == 7.0
    assert osm_road_width_m('primary', oneway='yes') == 7.0
    assert osm_road_width_m('no_such_class') == 4.5


def test_osm_errors(helsinki, tmp_path):
    pbf, world, _, _ = helsinki
    with pytest.raises(DatabaseError, match='does not exist'):
        from_osm(tmp_path / 'missing.osm.pbf', world.geo_origin, world.bounds)
    with pytest.raises(DatabaseError, match='no drivable OSM roads within'):
        from_osm(pbf, (47.3769, 8.5417), world.bounds)       # Zurich: not in the extract
    bad = tmp_path / 'bad.osm.pbf'
    bad.write_bytes(b'not a pbf')
    with pytest.raises(DatabaseError):
        from_osm(bad, world.geo_origin, world.bounds)


def test_cli_adds_osm_roads_to_a_geotiff_db(helsinki, tmp_path, capsys):
    """A real deployment: satellite GeoTIFF -> DB in its own frame -> OSM road prior -> eval."""
    from rewag_ros.sim.geotiff import write_world_geotiff
    pbf, world, a, b = helsinki
    tif = write_world_geotiff(world, tmp_path / 'sat.tif', mpp=2.0, block_px=256)
    # The DB frame is not the world's: origin 300 m west and 200 m south of it.
    lat0, lon0 = world.geo_origin
    origin = (lat0 - 200.0 / 111_200.0, lon0 - 300.0 / (111_200.0 * np.cos(np.radians(lat0))))
    db = tmp_path / 'db'
    assert rewag(['db', 'build', '--weights', str(WEIGHTS), '--imagery', str(tif), '--origin',
                  *map(str, origin), '--bounds', '60', '0', '540', '480', '--out', str(db),
                  '--allow-upsample']) == 0          # 2 m/px: 2.1x the model's 0.94 m/px
    assert rewag(['db', 'drivable', '--osm', str(pbf), '--db', str(db)]) == 0
    assert '% drivable' in capsys.readouterr().out
    opened = TileDatabase.open(db)
    m = opened.drivable
    assert m is not None and m.bounds == pytest.approx(opened.bounds)
    assert 'type: osm' in (db / 'drivable.yaml').read_text()
    mid = _in_frame(0.5 * (a + b), world.geo_origin, opened.geo_origin)
    x0, y0, x1, y1 = opened.bounds
    inside = (mid[:, 0] > x0) & (mid[:, 0] < x1) & (mid[:, 1] > y0) & (mid[:, 1] < y1)
    assert inside.sum() > 50
    assert m.contains(mid[inside]).all()
    # --world and --osm are alternatives, one of them is needed.
    with pytest.raises(SystemExit):
        rewag(['db', 'drivable', '--db', str(db)])
