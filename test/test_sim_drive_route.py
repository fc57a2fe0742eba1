"""Random routes: on the road, exact length, turns, smooth heading, deterministic."""

from types import SimpleNamespace

import numpy as np
import pytest
from sim_drive_helpers import grid_network

from rewag_ros.base.config import from_dict
from rewag_ros.base.errors import ConfigError, ShapeError, SimError
from rewag_ros.base.frames import wrap_angle
from rewag_ros.sim.drive import DriveConfig
from rewag_ros.sim.route import RouteConfig, offset_polyline, plan_route


def _dist_to_segments(p, a, b):
    """Distance of points ``p (M, 2)`` to the nearest segment a-b ``(E, 2)``: (M,)."""
    ab = b - a
    t = np.einsum('mek,ek->me', p[:, None] - a[None], ab) / np.sum(ab * ab, axis=1)
    t = np.clip(t, 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.min(np.linalg.norm(p[:, None] - closest, axis=2), axis=1)


def test_route_follows_the_right_lane_with_turns_and_smooth_heading():
    net = grid_network()
    cfg = RouteConfig()
    route = plan_route(net, 1200.0, cfg, np.random.default_rng(1))
    assert route.length_m == pytest.approx(1200.0)
    assert np.allclose(np.diff(route.s)[:-1], cfg.resample_m)
    step = np.linalg.norm(np.diff(route.xy, axis=0), axis=1)
    assert np.allclose(step, np.diff(route.s), rtol=0.02, atol=1e-3)  # arc length ~ chord
    a, b = net.nodes[net.edges[:, 0]], net.nodes[net.edges[:, 1]]
    d = _dist_to_segments(route.xy, a, b)
    offset = cfg.lane_offset_frac * 8.0
    assert d.max() < 4.0  # never off the carriageway (half width 4 m; corners cut inside)
    assert np.mean(np.abs(d - offset) < 0.05) > 0.8  # in the right lane, away from corners
    # Drives on the right: the nearest centre line is to the robot's left.
    mid = len(route.s) // 2
    left = np.array([-np.sin(route.yaw[mid]), np.cos(route.yaw[mid])])
    probe = route.xy[mid] + offset * left
    assert _dist_to_segments(probe[None], a, b)[0] < 0.1
    # Turns included; heading continuous and tangent to the path.
    total_turn = np.abs(np.diff(route.yaw_unwrapped)).sum()
    assert total_turn > np.pi
    assert np.abs(np.diff(route.yaw_unwrapped)).max() < 0.2
    tangent = np.arctan2(*np.diff(route.xy, axis=0)[:, ::-1].T)
    assert np.abs(wrap_angle(tangent - route.yaw[:-1])).max() < 0.15


def test_route_is_deterministic_per_seed():
    net = grid_network()
    a = plan_route(net, 500.0, RouteConfig(), np.random.default_rng(4))
    b = plan_route(net, 500.0, RouteConfig(), np.random.default_rng(4))
    c = plan_route(net, 500.0, RouteConfig(), np.random.default_rng(5))
    assert np.array_equal(a.xy, b.xy) and np.array_equal(a.node_path, b.node_path)
    assert not np.array_equal(a.xy[: len(c.xy)], c.xy[: len(a.xy)])


def test_speed_slows_in_corners_and_time_is_monotonic():
    cfg = RouteConfig()
    route = plan_route(grid_network(), 800.0, cfg, np.random.default_rng(2))
    t, v = route.timing(cfg)
    assert np.all(np.diff(t) > 0)
    assert v.min() >= cfg.min_speed_mps - 1e-9 and v.max() <= cfg.speed_mps + 1e-9
    kappa = np.abs(route.curvature())
    assert v[kappa > 0.05].mean() < v[kappa < 1e-4].mean()
    assert 800.0 / cfg.speed_mps <= t[-1] <= 800.0 / cfg.min_speed_mps


def test_dead_end_makes_a_u_turn_on_the_road():
    net = SimpleNamespace(nodes=np.array([[0.0, 0.0], [200.0, 0.0]]), edges=np.array([[0, 1]]),
                          edge_width_m=np.array([8.0]))
    route = plan_route(net, 700.0, RouteConfig(), np.random.default_rng(0))
    assert route.length_m == pytest.approx(700.0)
    assert np.abs(route.xy[:, 1]).max() < 4.0  # the U-turn stays on the 8 m carriageway
    assert np.abs(np.diff(route.yaw_unwrapped)).max() < 0.2


def test_offset_polyline_right_angle_mitre():
    pts = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])  # east then north: left turn
    out = offset_polyline(pts, np.array([1.0, 1.0]))
    assert np.allclose(out, [[0.0, -1.0], [11.0, -1.0], [11.0, 10.0]])


def test_bad_networks_raise():
    with pytest.raises(SimError):
        plan_route(SimpleNamespace(nodes=np.zeros((2, 2)), edges=np.zeros((0, 2), int)),
                   100.0, RouteConfig(), np.random.default_rng(0))
    with pytest.raises(ShapeError):
        plan_route(SimpleNamespace(nodes=np.zeros((2, 3)), edges=np.array([[0, 1]])),
                   100.0, RouteConfig(), np.random.default_rng(0))
    with pytest.raises(SimError):
        plan_route(grid_network(), -5.0, RouteConfig(), np.random.default_rng(0))


def test_drive_config_merges_partial_yaml_and_rejects_bad_values():
    cfg = from_dict(DriveConfig, {'seed': 4, 'sensors': {'odom_noise_frac': 0.05},
                                  'route': {'speed_mps': 9.0}})
    assert cfg.sensors.odom_noise_frac == 0.05 and cfg.sensors.heading_noise_frac == 0.01
    assert cfg.route.speed_mps == 9.0 and cfg.frame_spacing_m == 10.0
    for bad in ({'frame_spacing_m': 0.0}, {'storage': 'bag1'}, {'sensors': {'nope': 1}},
                {'route': {'min_speed_mps': 12.0}}, {'sensors': {'heading_noise_frac': -1.0}}):
        with pytest.raises(ConfigError):
            from_dict(DriveConfig, bad)


def test_odd_graphs_still_give_smooth_drivable_routes():
    """Random graphs (duplicate nodes, hairpins, tiny edges, loops) -> bounded curvature."""
    rng = np.random.default_rng(0)
    cfg = RouteConfig()
    for trial in range(12):
        n = int(rng.integers(5, 60))
        nodes = rng.uniform(0, 500, (n, 2))
        nodes[rng.integers(0, n, 3)] = nodes[0]
        edges = [(i, int(rng.integers(0, i))) for i in range(1, n)]
        edges += [tuple(rng.integers(0, n, 2)) for _ in range(n // 3)]
        arc = nodes[0] + 30 * np.column_stack([np.cos(np.linspace(0, 3, 25)),
                                               np.sin(np.linspace(0, 3, 25))])
        edges += [(n + i, n + i + 1) for i in range(24)] + [(0, n)]
        net = SimpleNamespace(nodes=np.vstack([nodes, arc]), edges=np.array(edges),
                              edge_width_m=rng.uniform(3, 20, len(edges)))
        length = float(rng.uniform(50, 800))
        route = plan_route(net, length, cfg, np.random.default_rng(trial))
        assert route.length_m == pytest.approx(length)
        assert np.isfinite(route.xy).all()
        step = np.abs(np.diff(route.yaw_unwrapped))
        assert step.max() <= cfg.resample_m / cfg.min_radius_m + 1e-9
