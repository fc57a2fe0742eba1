"""Drivable-area map: rasterisation, lookup, file round trip, the road prior and road init."""

import numpy as np
import pytest
from test_filter_localizer import stripe_model_and_db

from rewag_ros.base.errors import ConfigError, DatabaseError, ShapeError
from rewag_ros.localization.localizer import Localizer, LocalizerConfig
from rewag_ros.maps.drivable import DrivableConfig, DrivableMap, from_segments
from rewag_ros.maps.tile_db import TileDatabase


def _road(margin=1.0, mpp=0.5):
    # One 10 m wide east-west road from (20, 50) to (120, 50) over a 200 x 100 m area.
    return from_segments(np.array([[20.0, 50.0]]), np.array([[120.0, 50.0]]), np.array([5.0]),
                         (0.0, 0.0, 200.0, 100.0), DrivableConfig(mpp=mpp, margin_m=margin))


def test_segment_band_width_caps_and_outside():
    m = _road()
    assert m.mask.shape == (200, 400) and m.bounds == (0.0, 0.0, 200.0, 100.0)
    pts = np.array([[70.0, 50.0], [70.0, 55.5], [70.0, 44.6], [70.0, 57.0], [70.0, 43.0],
                    [15.0, 50.0], [127.5, 50.0], [170.0, 50.0], [-1.0, 50.0], [np.nan, 50.0]])
    np.testing.assert_array_equal(
        m.contains(pts), [True, True, True, False, False, True, False, False, False, False])
    # Band area ~ 12 m x 100 m (+ round caps) of 200 x 100 m.
    assert 0.06 < m.fraction < 0.07
    with pytest.raises(ShapeError):
        m.contains(np.zeros((3, 3)))


def test_thin_road_never_vanishes_and_config_checks():
    m = from_segments(np.array([[0.0, 0.0]]), np.array([[50.0, 0.0]]), np.array([0.1]),
                      (-10.0, -10.0, 60.0, 10.0), DrivableConfig(mpp=4.0, margin_m=0.0))
    assert m.contains(np.array([[25.0, 0.0]]))[0]
    with pytest.raises(ConfigError, match='mpp'):
        DrivableConfig(mpp=0.0)
    with pytest.raises(ConfigError, match='margin'):
        DrivableConfig(margin_m=-1.0)
    with pytest.raises(ShapeError):
        from_segments(np.zeros((2, 2)), np.zeros((2, 2)), np.zeros(3), (0, 0, 1, 1))


def test_file_round_trip_and_corrupt_file(tmp_path):
    m = _road()
    m.save(tmp_path, DrivableConfig(mpp=0.5, margin_m=1.0), {'type': 'test'})
    back = DrivableMap.load(tmp_path)
    np.testing.assert_array_equal(back.mask, m.mask)
    assert (back.xmin, back.ymin, back.mpp) == (m.xmin, m.ymin, m.mpp)
    assert 'margin_m: 1.0' in (tmp_path / 'drivable.yaml').read_text()
    (tmp_path / 'drivable.npz').write_bytes(b'not an npz')
    with pytest.raises(DatabaseError, match='rewag db drivable'):
        DrivableMap.load(tmp_path)


def _cross():
    # an east-west road (y = 50) and a north-south one (x = 100) crossing, 10 m wide each
    return from_segments(np.array([[0.0, 50.0], [100.0, 0.0]]),
                         np.array([[200.0, 50.0], [100.0, 100.0]]), np.array([5.0, 5.0]),
                         (0.0, 0.0, 200.0, 100.0), DrivableConfig(mpp=1.0, margin_m=0.0))


def test_road_directions_answer_along_which_heading_a_cell_can_be_driven(tmp_path):
    m = _cross()
    ew, ns, cross = [40.0, 50.0], [100.0, 20.0], [100.0, 50.0]
    pts = np.array([ew, ns, cross, [40.0, 80.0]])
    np.testing.assert_array_equal(m.contains(pts), [True, True, True, False])
    tol = np.radians(20.0)
    for heading, want in ((0.0, [True, False, True, False]),      # east
                          (np.pi, [True, False, True, False]),    # west: a road has no way
                          (np.pi / 2, [False, True, True, False]),  # north
                          (np.radians(-80.0), [False, True, True, False]),
                          (np.pi / 4, [False, False, False, False])):  # diagonal: no such road
        np.testing.assert_array_equal(m.contains(pts, heading, tol), want, err_msg=str(heading))
    assert m.contains(pts, np.pi / 4, np.radians(50.0))[:3].all()  # wide enough for both
    assert m.direction_bits(np.radians(10.0), 0.0) == 0b1            # bin 0: [0, 22.5) deg
    assert m.direction_bits(np.radians(190.0), 0.0) == 0b1           # mod 180
    assert m.direction_bits(0.0, np.radians(30.0)).bit_count() == 4  # bins 6, 7, 0, 1
    assert m.direction_bits(0.0, np.pi / 2) == 0xFF
    m.save(tmp_path)
    back = DrivableMap.load(tmp_path)
    np.testing.assert_array_equal(back.directions, m.directions)
    old = DrivableMap(m.mask, m.xmin, m.ymin, m.mpp)    # a file written before directions
    old.save(tmp_path / 'old')
    old = DrivableMap.load(tmp_path / 'old')
    assert old.directions is None and old.contains(pts)[:3].all()
    with pytest.raises(DatabaseError, match='no road directions'):
        old.contains(pts, 0.0, tol)
    with pytest.raises(ShapeError, match='road directions'):
        DrivableMap(m.mask, 0.0, 0.0, 1.0, m.directions[1:])


@pytest.fixture(scope='module')
def setup(tmp_path_factory):
    return stripe_model_and_db(tmp_path_factory.mktemp('db'))


def test_localizer_road_prior_is_an_exact_log_penalty(setup, tmp_path):
    model, db = setup
    with pytest.raises(ConfigError, match='road_prior: always needs .* `rewag db drivable'):
        Localizer(LocalizerConfig(particles=10, road_prior='always'), model, db)
    assert not Localizer(LocalizerConfig(particles=10), model, db).road_prior   # auto, no map
    road = from_segments(np.array([[0.0, 90.0]]), np.array([[240.0, 90.0]]), np.array([6.0]),
                         db.bounds, DrivableConfig(mpp=1.0, margin_m=0.0))
    road.save(db.path)
    with_map = TileDatabase.open(db.path)
    assert with_map.drivable is not None
    frame = np.random.default_rng(0).integers(0, 255, (96, 128, 3), dtype=np.uint8)
    lls = []
    for pen, prior in ((0.0, 'auto'), (2.5, 'auto'), (2.5, 'never')):
        loc = Localizer(LocalizerConfig(particles=6, drivable_penalty=pen, road_prior=prior),
                        model, with_map)
        assert loc.road_prior == (prior == 'auto')
        loc.filter.xy = np.array([[10.0, 90.0], [100.0, 93.0], [200.0, 20.0], [50.0, 150.0],
                                  [120.0, 110.0], [-5.0, 90.0]])
        loc.filter.yaw = np.zeros(6)
        lls.append(loc.log_likelihood(loc.ground_base(frame, None)))
    diff = lls[1][:5] - lls[0][:5]
    np.testing.assert_allclose(diff, [0.0, 0.0, -2.5, -2.5, -2.5], atol=1e-12)
    np.testing.assert_allclose(lls[2][:5], lls[0][:5], atol=1e-12)   # never: no penalty
    assert np.isneginf(lls[0][5]) and np.isneginf(lls[1][5])   # outside the DB: zero weight


def test_localizer_road_prior_draws_particles_on_roads_only(setup, tmp_path):
    model, db = setup
    road = from_segments(np.array([[0.0, 90.0]]), np.array([[240.0, 90.0]]), np.array([6.0]),
                         db.bounds, DrivableConfig(mpp=1.0, margin_m=0.0))
    road.save(db.path)
    with_map = TileDatabase.open(db.path)
    cfg = LocalizerConfig(particles=3000, seed=2)     # the default: auto, the DB has a map
    loc = Localizer(cfg, model, with_map)
    assert with_map.drivable.contains(loc.filter.xy).all()          # uniform init
    loc.initialize_gaussian([120.0, 100.0], np.eye(2) * 50.0 ** 2)
    assert with_map.drivable.contains(loc.filter.xy).all()
    assert np.abs(loc.filter.xy[:, 1] - 90.0).max() <= 6.0 + 1.0   # half width + one cell
    plain = Localizer(LocalizerConfig(particles=3000, seed=2, road_prior='never'), model, with_map)
    assert with_map.drivable.contains(plain.filter.xy).mean() < 0.2


def test_localizer_start_on_roads_along_the_compass_heading(setup):
    model, db = setup
    with pytest.raises(ConfigError, match=r'\[0, 90\]'):
        LocalizerConfig(init_heading_tolerance_deg=120.0)
    with pytest.raises(ConfigError, match="valid: \\['auto', 'always', 'never'\\]"):
        LocalizerConfig(road_prior='yes')
    xmin, ymin, xmax, ymax = db.bounds
    ym, xm = 0.5 * (ymin + ymax), 0.5 * (xmin + xmax)
    roads = from_segments(np.array([[xmin, ym], [xm, ymin]]), np.array([[xmax, ym], [xm, ymax]]),
                          np.array([5.0, 5.0]), db.bounds, DrivableConfig(mpp=1.0, margin_m=0.0))
    DrivableMap(roads.mask, roads.xmin, roads.ymin, roads.mpp).save(db.path)   # no directions
    cfg = LocalizerConfig(particles=2000, init_heading_tolerance_deg=20.0)
    with pytest.raises(ConfigError, match='road directions'):
        Localizer(cfg, model, TileDatabase.open(db.path))
    roads.save(db.path)
    loc = Localizer(cfg, model, TileDatabase.open(db.path))
    on_ns = np.abs(loc.filter.xy[:, 0] - xm) <= 6.0
    on_ew = np.abs(loc.filter.xy[:, 1] - ym) <= 6.0
    assert (on_ns | on_ew).all() and on_ns.mean() > 0.2 and on_ew.mean() > 0.2   # no compass
    loc.set_heading(0.0, np.pi / 2)             # heading north: the north-south road only
    loc.initialize_uniform()
    assert (np.abs(loc.filter.xy[:, 0] - xm) <= 6.0).all()
    loc.initialize_gaussian([xm + 40.0, ym], np.eye(2) * 30.0 ** 2)
    assert (np.abs(loc.filter.xy[:, 0] - xm) <= 6.0).all()
