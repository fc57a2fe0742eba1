"""Localizer plumbing with the real model API (tiny random network) and a real tile DB."""

import numpy as np
import pytest
import torch

from rewag_ros.base.errors import ConfigError, LocalizationError
from rewag_ros.localization.localizer import Localizer, LocalizerConfig
from rewag_ros.maps.tile_db_builder import DbBuildConfig
from rewag_ros.maps.tile_db_builder import build as build_db
from rewag_ros.model import ModelConfig, build_model


class StripeSource:
    """Tiny deterministic satellite map (4 x 3 tiles of 60 m)."""

    bounds = (0.0, 0.0, 240.0, 180.0)
    geo_origin = (47.0, 8.0)

    def render_satellite(self, xmin, ymin, xmax, ymax, px):
        """Render a north-up window."""
        xs = np.linspace(xmin, xmax, px)
        ys = np.linspace(ymax, ymin, px)
        x, y = np.meshgrid(xs, ys)
        v = 127 + 100 * np.sin(x / 13.0) + 20 * np.cos(y / 7.0)
        return np.stack([v, 255 - v, (x + y) % 255], -1).clip(0, 255).astype(np.uint8)


def stripe_model_and_db(folder):
    """Build a tiny random model and its `StripeSource` tile DB in ``folder``."""
    model = build_model(ModelConfig(backbone='tiny'), seed=0)
    db = build_db(StripeSource(), model, folder, DbBuildConfig(show_progress=False))
    return model, db


@pytest.fixture(scope='module')
def setup(tmp_path_factory):
    return stripe_model_and_db(tmp_path_factory.mktemp('db'))


def _frame(seed=0):
    return np.random.default_rng(seed).integers(0, 255, (96, 128, 3), dtype=np.uint8)


def test_poses_and_tiles_are_the_interface_pose_vector(setup):
    model, db = setup
    loc = Localizer(LocalizerConfig(particles=4), model, db)
    loc.filter.xy = np.array([[30.0, 30.0], [100.0, 20.0], [239.0, 179.0], [-5.0, 10.0]])
    loc.filter.yaw = np.array([0.0, np.pi / 2, np.pi, -np.pi / 4])
    poses, ids = loc.poses_and_tiles()
    np.testing.assert_array_equal(ids, [0, 1, 11, -1])
    np.testing.assert_allclose(poses[0], [0, 0, 1, 0], atol=1e-7)
    np.testing.assert_allclose(poses[1], [10 / 30, -10 / 30, 0, 1], atol=1e-7)
    np.testing.assert_allclose(poses[2], [29 / 30, 29 / 30, -1, 0], atol=1e-6)
    assert poses.dtype == np.float32


def test_update_matches_direct_network_call(setup):
    model, db = setup
    cfg = LocalizerConfig(particles=3000, seed=1, resample_threshold=0.0)
    loc = Localizer(cfg, model, db)
    assert not loc.should_update()
    with pytest.raises(LocalizationError, match='heading'):
        loc.update(_frame(), None, 0.0)
    loc.filter.initialize_gaussian([120.0, 90.0], np.eye(2) * 80.0 ** 2)
    loc.set_heading(0.0, 0.3)
    loc.add_odometry(0.0, 0.0, 0.0, 0.0)
    assert loc.should_update()
    est = loc.update(_frame(), None, 0.0)
    assert est.n_particles == 3000 and np.isfinite(est.mean).all()
    for key in ('base_s', 'predict_s', 'measure_s', 'filter_s', 'update_s', 'similarity_s'):
        assert loc.last_timing[key] >= 0
    ids, _ = db.locate(loc.particles)
    w = np.exp(loc.log_weights)
    assert np.all(w[ids < 0] == 0) and (ids < 0).any() and w[ids >= 0].sum() == pytest.approx(1)
    # The deduplicated fast path equals the network evaluated pose by pose on its own tile.
    poses, ids = loc.poses_and_tiles()
    pick = np.flatnonzero(ids >= 0)[:50]
    base = loc.ground_base(_frame(), None)
    direct = model.ground_similarity(base, torch.from_numpy(poses[pick]),
                                     torch.from_numpy(db.embeddings[ids[pick]].astype(np.float32)))
    np.testing.assert_allclose(loc.last_similarity[pick], direct.numpy(), atol=1e-5)
    assert np.all(np.abs(loc.last_similarity[pick]) <= 1.0 + 1e-6)


def test_four_tile_measurement_is_the_mean_of_direct_calls_and_has_no_seam(setup):
    model, db = setup
    base = None
    sims = {}
    # Particles at 0.01 m either side of the edge x = 120 m between tiles 1 and 2 of row 0,
    # one in the corner tile 0 (only 2 x 2 neighbourhood inside the grid) and one outside.
    xy = np.array([[119.99, 40.0], [120.01, 40.0], [10.0, 10.0], [-5.0, 10.0]])
    for views in (1, 4):
        loc = Localizer(LocalizerConfig(particles=4, measurement_tiles=views), model, db)
        loc.filter.xy = xy.copy()
        loc.filter.yaw = np.full(4, 0.4)
        base = loc.ground_base(_frame(3), None)
        loc.log_likelihood(base)
        sims[views] = loc.last_similarity.copy()
    assert np.isnan(sims[4][3]) and np.isnan(sims[1][3])
    # Same four tiles on both sides of the edge, continuous poses: no jump.
    assert abs(sims[4][0] - sims[4][1]) < 1e-3
    assert abs(sims[1][0] - sims[1][1]) > 10 * abs(sims[4][0] - sims[4][1])

    def direct(p_xy, tile_xy):
        ids, _ = db.locate(np.array([tile_xy]))
        c = db.grid.center_of_flat(ids)[0]
        pose = np.array([[(p_xy[0] - c[0]) / 30, (p_xy[1] - c[1]) / 30, np.cos(0.4),
                          np.sin(0.4)]], np.float32)
        return float(model.ground_similarity(
            base, torch.from_numpy(pose),
            torch.from_numpy(db.embeddings[ids].astype(np.float32)))[0])

    # Particle 0 lies in tile (1, 0) east of its centre and north of it: neighbours are
    # (2, 0), (1, 1), (2, 1). Particle 2 in corner tile (0, 0), south-west of its centre: its
    # only neighbourhood inside the grid is the tile itself (the others are outside).
    want0 = np.mean([direct(xy[0], t) for t in ((90, 30), (150, 30), (90, 90), (150, 90))])
    assert sims[4][0] == pytest.approx(want0, abs=1e-5)
    assert sims[4][2] == pytest.approx(direct(xy[2], (30, 30)), abs=1e-5)
    with pytest.raises(ConfigError, match='measurement_tiles'):
        LocalizerConfig(measurement_tiles=2)


def test_motion_thresholds_and_exact_prediction(setup):
    model, db = setup
    cfg = LocalizerConfig(particles=100, init_mode='pose', init_mean=(50.0, 50.0),
                          dist_noise_frac=0.0, heading_noise_frac=0.0, update_min_d=5.0,
                          update_min_a=0.5)
    loc = Localizer(cfg, model, db)
    loc.set_heading(0.0, np.pi / 2)             # facing north
    loc.add_odometry(0.0, 10.0, 10.0, 1.0)      # odom frame: arbitrary origin and yaw
    loc.update(_frame(), None, 0.0)
    assert not loc.should_update()
    fwd = np.array([np.cos(1.0), np.sin(1.0)])
    loc.add_odometry(1.0, *(np.array([10.0, 10.0]) + 4 * fwd), 1.0)
    assert loc.motion_since_update() == pytest.approx((4.0, 0.0))
    assert not loc.should_update()
    loc.add_odometry(2.0, *(np.array([10.0, 10.0]) + 6 * fwd), 1.0)
    assert loc.should_update()
    np.testing.assert_allclose(loc.estimate().mean, [50.0, 56.0], atol=1e-9)  # pending motion
    loc.update(_frame(), None, 2.0)
    np.testing.assert_allclose(loc.particles, [[50.0, 56.0]] * 100, atol=1e-9)
    np.testing.assert_allclose(loc.headings, np.pi / 2)
    assert loc.motion_since_update() == (0.0, 0.0)
    loc.add_odometry(3.0, *(np.array([10.0, 10.0]) + 6 * fwd), 1.6)
    assert loc.motion_since_update() == pytest.approx((0.0, 0.6))
    assert loc.should_update()                  # a pure turn also triggers an update
    assert not loc.add_odometry(1.0, 0, 0, 0)   # time went backwards: baseline reset
    loc.reset_motion_baseline()
    assert loc.add_odometry(1.5, 3, 3, 0)


def test_deterministic_and_config_checks(setup):
    model, db = setup

    def run():
        loc = Localizer(LocalizerConfig(particles=500, seed=5), model, db)
        loc.set_heading(0.0, 0.0)
        for k in range(3):
            loc.add_odometry(float(k), 6.0 * k, 0.0, 0.0)
            loc.update(_frame(k), None, float(k))
        return loc.particles.copy()
    np.testing.assert_array_equal(run(), run())
    with pytest.raises(ConfigError, match='wag'):
        Localizer(LocalizerConfig(variant='wag'), model, db)
    with pytest.raises(ConfigError, match='init_mean'):
        LocalizerConfig(init_mode='gaussian')
    loc = Localizer(LocalizerConfig(particles=200, init_mode='gaussian', init_mean=(1e5, 0.0),
                                    init_std_m=1.0), model, db)
    loc.reinitialize_global()
    assert loc.filter.inside().all()
