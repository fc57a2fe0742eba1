"""Procedural world: determinism, save/load, road graph vs rasters, chunk pool consistency."""

import numpy as np
import pytest

from rewag_ros.base.errors import GeometryError, SimError
from rewag_ros.sim import materials as M
from rewag_ros.sim.world import World


@pytest.fixture(scope='module')
def world():
    return World.procedural(seed=5, size_km=1.0)


def test_bounds_and_origin(world):
    xmin, ymin, xmax, ymax = world.bounds
    assert (xmin, ymin, xmax, ymax) == (-500.0, -500.0, 500.0, 500.0)
    lat, lon = world.geo_origin
    la, lo, _ = world.ltp.to_geodetic(0.0, 0.0)
    assert abs(la - lat) < 1e-9 and abs(lo - lon) < 1e-9


def test_road_network_shapes_and_rasters_agree(world):
    net = world.road_network()
    assert net.nodes.shape[1] == 2 and net.edges.shape[1] == 2
    assert len(net.edge_class) == len(net.edges) == len(net.edge_width_m)
    assert net.num_edges > 50
    assert set(np.unique(net.edge_class)) <= {0, 1, 2, 3, 4}
    # every edge centre line is drawn as road (or marking) in the rasters
    a, b = net.segments()
    f = np.linspace(0.2, 0.8, 7)
    pts = (a[:, None] + f[None, :, None] * (b - a)[:, None]).reshape(-1, 2)
    inside = np.all(np.abs(pts) < 160, axis=1)
    _, mat = world.surface(pts[inside])
    roadish = np.isin(mat, [M.ROAD, M.ROAD_MAIN, M.MARK_WHITE, M.MARK_YELLOW])
    assert roadish.mean() > 0.97
    # points 25 m away from any road are not road
    rng = np.random.default_rng(0)
    q = rng.uniform(-150, 150, (3000, 2))
    d, _ = net.distance(q)
    far = q[d > 25.0]
    _, mat = world.surface(far)
    assert np.isin(mat, [M.ROAD, M.ROAD_MAIN]).mean() < 0.01


def test_world_has_varied_content(world):
    rng = np.random.default_rng(1)
    h, mat = world.surface(rng.uniform(-160, 160, (20000, 2)))
    counts = np.bincount(mat, minlength=M.NUM_MATERIALS) / len(mat)
    for m in (M.GRASS, M.ROAD, M.SIDEWALK, M.BUILDING, M.TREE):
        assert counts[m] > 0.01, M.NAMES[m]
    b = h[mat == M.BUILDING]
    assert b.min() >= 4.0 and b.max() <= 83.0 and b.max() > 15.0


def test_determinism_and_seed_dependence(world):
    other = World.procedural(seed=5, size_km=1.0)
    a = world.render_satellite(-100, -100, -40, -40, 128)
    b = other.render_satellite(-100, -100, -40, -40, 128)
    assert a.tobytes() == b.tobytes()
    g1 = world.render_ground(10.0, 20.0, 0.3)
    g2 = other.render_ground(10.0, 20.0, 0.3)
    assert g1.tobytes() == g2.tobytes()
    diff = World.procedural(seed=6, size_km=1.0).render_satellite(-100, -100, -40, -40, 128)
    assert np.abs(diff.astype(int) - a).mean() > 5


def test_save_load_round_trip(world, tmp_path):
    world.save(tmp_path / 'w')
    assert (tmp_path / 'w' / 'world.yaml').is_file()
    again = World.load(tmp_path / 'w')
    assert again.cfg == world.cfg
    assert np.array_equal(again.road_network().edges, world.road_network().edges)
    x, y = world.road_network().nodes[3]
    assert np.array_equal(again.render_ground(x, y, 1.0), world.render_ground(x, y, 1.0))
    with pytest.raises(SimError):
        World.load(tmp_path / 'missing')


def test_chunk_order_does_not_matter():
    a = World.procedural(seed=8, size_km=1.0)
    b = World.procedural(seed=8, size_km=1.0)
    b.render_satellite(100, 100, 300, 300, 200)       # fill b's cache in another order first
    lay_a = a.pool.window(-70.0, 30.0, 300)
    lay_b = b.pool.window(-70.0, 30.0, 300)
    for k in ('height', 'mat', 'top', 'side'):
        assert np.array_equal(getattr(lay_a, k), getattr(lay_b, k))


def test_outside_bounds_rejected(world):
    with pytest.raises(GeometryError):
        world.render_ground(900.0, 0.0, 0.0)


def test_city_scale_plan_is_cheap():
    from rewag_ros.sim.city import CityPlan
    from rewag_ros.sim.config import WorldConfig
    plan = CityPlan(WorldConfig(seed=1, size_km=15.4))
    assert plan.net.num_edges > 20000
    assert plan.half * 2 >= 256 * 60
