"""Mode check: the heaviest places of the cloud re-scored by the field's teacher on the imagery."""

from dataclasses import replace

import numpy as np
import pytest
import torch
from test_field_map import PixelStripes
from test_filter_localizer import stripe_model_and_db

from rewag_ros.base.errors import ConfigError, DatabaseError, ShapeError
from rewag_ros.localization.localizer import Localizer, LocalizerConfig
from rewag_ros.localization.mode_check import ModeCheck
from rewag_ros.maps.field_map import FieldMap, FieldMapConfig
from rewag_ros.model.backbone import build_backbone
from rewag_ros.model.field_ground import FieldGround, field_identity
from rewag_ros.model.field_table import FieldTable, FieldTableConfig
from rewag_ros.model.view_warp import ViewWarpMatcher, aerial_view
from rewag_ros.model.warp_field import WarpField, WarpFieldConfig

TABLE = FieldTableConfig(rows=3, norm_headings=8)
TRUE, WRONG = (90.0, 90.0), (210.0, 30.0)       # map frame, centres of two 60 m cells


@pytest.fixture(scope='module')
def scene(tmp_path_factory):
    """Build a stripe DB, a small random colour field, its stored field map, a true view."""
    torch.set_num_threads(1)
    _, db = stripe_model_and_db(tmp_path_factory.mktemp('modecheck') / 'db')
    torch.manual_seed(0)
    field = WarpField(WarpFieldConfig(hidden=16, dims=8), build_backbone('efficientnet_lite0',
                                                                         pretrained=True)).eval()
    fmap = FieldMap.build(field, PixelStripes(), db.bounds, FieldMapConfig(table=TABLE))
    fmap.save(db.path, FieldMapConfig(table=TABLE))
    ground = FieldGround(field, db.tile_size_m)
    # the camera sees exactly what the imagery shows from the true pose, facing north-east
    view = fmap.view_at(*TRUE, np.pi / 4)
    return ground, db, fmap, view


def _two_modes(n=2000, seed=0):
    """Half the particles scattered 5 m around TRUE, half around WRONG, all facing yaw pi/4."""
    rng = np.random.default_rng(seed)
    centre = np.repeat(np.array([TRUE, WRONG]), n // 2, axis=0)
    return centre + rng.normal(0.0, 5.0, (n, 2)), np.full(n, np.pi / 4)


def test_the_map_stores_its_imagery_and_warps_it_as_the_view_warp_matcher_does(scene):
    ground, db, fmap, view = scene
    side = fmap.table.side
    assert fmap.aerial.shape == (side, side, 3) and fmap.aerial.dtype == np.uint8
    loaded = FieldMap.load(db.path, db.bounds, ground.identity)
    assert np.array_equal(loaded.aerial, fmap.aerial)
    # map pose -> the square's centre offset and compass heading (ENU yaw pi/4 = heading pi/4)
    cfg = fmap.table.field_cfg
    want = aerial_view(fmap.aerial, cfg.aerial_mpp, cfg.view, TRUE[0] - fmap.centre[0],
                       TRUE[1] - fmap.centre[1], np.pi / 4)
    assert np.array_equal(view, want) and view.shape == (192, 256, 3)
    # a table laid out for the robot's own camera height: the warps use that height too
    low = FieldTableConfig(rows=3, norm_headings=8, camera_height_m=1.5)
    t = fmap.table
    table = FieldTable.from_arrays(t.field_cfg, t.side, t.z, t.norms, low)
    robot = FieldMap(table, fmap.centre, fmap.bounds, fmap.identity, fmap.aerial)
    want = aerial_view(fmap.aerial, cfg.aerial_mpp, replace(cfg.view, camera_height_m=1.5),
                       TRUE[0] - fmap.centre[0], TRUE[1] - fmap.centre[1], np.pi / 4)
    assert np.array_equal(robot.view_at(*TRUE, np.pi / 4), want)
    assert not np.array_equal(want, view)
    # the field's teacher descriptor is the view-warp matcher's, on the same backbone
    vw = ViewWarpMatcher(cfg.view, backbone=ground.field.backbone)
    two = np.stack([view, fmap.view_at(*WRONG, 0.0)])
    assert np.allclose(ground.teacher_descriptors(two), vw.descriptors(two), atol=1e-5)


def test_cells_are_the_heaviest_places_and_one_mode_is_not_checked(scene):
    ground, _, fmap, _ = scene
    check = ModeCheck(ground, fmap, modes=3, sigma=0.15, cell_m=60.0)
    xy, _ = _two_modes()
    log_w = np.where(np.arange(len(xy)) < len(xy) // 2, 0.0, -1.0)      # TRUE's half heavier
    cell, top = check.cells(xy, log_w)
    assert top.size >= 2
    # the heaviest cell is TRUE's cell, the next one WRONG's
    assert np.all(np.floor(xy[cell == top[0]] / 60) == np.floor(np.array(TRUE) / 60))
    assert np.any(np.all(np.floor(xy[cell == top[1]] / 60) == np.floor(np.array(WRONG) / 60), 1))
    # one cell holding 99 % of the weight: a single mode, nothing to compare, no CNN pass
    lonely = np.where(np.arange(len(xy)) < len(xy) // 2, 0.0, -20.0)
    inside = np.all(np.floor(xy / 60) == np.floor(np.array(TRUE) / 60), 1)
    lonely[~inside] = -20.0
    assert check.cells(xy, lonely)[1].size == 0
    assert check.log_likelihood(scene[3], xy, np.zeros(len(xy)), lonely) == 0.0
    # a far-flung cloud (cell ids compacted): the same heaviest cells
    far = np.r_[xy, [[5e6, -5e6]] * 3]
    cell_far, top_far = check.cells(far, np.r_[log_w, [-5.0] * 3])
    assert np.array_equal(cell_far[:len(xy)][:, None] == top_far[:2], cell[:, None] == top[:2])
    assert check.cells(np.zeros((0, 2)), np.zeros(0))[1].size == 0
    with pytest.raises(ShapeError, match=r'xy \(N, 2\)'):
        check.cells(xy[:, :1], log_w)
    with pytest.raises(ShapeError, match='yaw must be'):
        check.log_likelihood(scene[3], xy, np.zeros(3), log_w)


def test_the_true_place_outscores_a_wrong_one_and_unchecked_particles_get_the_worst(scene):
    ground, _, fmap, view = scene
    check = ModeCheck(ground, fmap, modes=4, sigma=0.15, cell_m=60.0)
    xy, yaw = _two_modes()
    far = np.array([[30.0, 150.0]])                # a few particles in a third, lighter cell
    xy, yaw = np.r_[xy, far.repeat(5, 0)], np.r_[yaw, np.full(5, np.pi / 4)]
    log_w = np.zeros(len(xy))
    ll = check.log_likelihood(view, xy, yaw, log_w)
    assert ll.shape == (len(xy),) and np.isfinite(ll).all()
    poses, scores = check.last_poses, check.last_scores
    assert len(poses) == 3 and np.allclose(poses[:, 2], np.pi / 4)
    k_true = int(np.argmin(np.hypot(*(poses[:, :2] - TRUE).T)))
    assert np.hypot(*(poses[k_true, :2] - TRUE)) < 1.0        # the weighted mean of the mode
    assert scores[k_true] == scores.max() and scores[k_true] > 0.9
    near_true = np.hypot(*(xy - TRUE).T) < 20
    near_wrong = np.hypot(*(xy - WRONG).T) < 20
    assert ll[near_true].min() > ll[near_wrong].max()
    # the per-cell likelihood is the Gaussian on (1 - cosine) with the check's sigma
    assert np.isclose(ll[near_true][0], -(1 - scores[k_true]) ** 2 / (2 * 0.15 ** 2))
    # with only two cells checked, the third cell's particles get the worst checked value
    two = ModeCheck(ground, fmap, modes=2, sigma=0.15, cell_m=60.0)
    ll2 = two.log_likelihood(view, xy, yaw, log_w)
    assert np.allclose(ll2[-5:], ll2[:-5].min())


def test_the_localizer_adds_the_check_to_the_field_maps_scores(scene):
    ground, db, fmap, view = scene
    xy, yaw = _two_modes(600)
    mass, log_w = {}, {}
    for modes in (0, 4):
        loc = Localizer(LocalizerConfig(particles=600, measurement_sigma=0.4, seed=0,
                                        mode_check_modes=modes), ground, db, field_map=fmap)
        loc.set_heading(0.0, np.pi / 4)
        loc.filter.xy, loc.filter.yaw = xy.copy(), yaw.copy()
        # the camera frame is the true view itself: the field's crop leaves it as it is
        assert np.array_equal(loc.ground_view(view, None), view)
        loc.update(view, None, 1.0)
        assert loc.last_timing['resampled'] == 0.0
        log_w[modes] = loc.log_weights.copy()
        near_true = np.hypot(*(loc.particles - TRUE).T) < 30
        mass[modes] = np.exp(log_w[modes])[near_true].sum()
        assert ('mode_check_s' in loc.last_timing) == (modes > 0)
    # the same particles (same seed), the check's log-likelihood added: per place, the
    # Gaussian of the default sigma on the teacher's cosine of that place
    check = loc.mode_check
    assert check.sigma == 0.5 and check.last_scores.size == check.places == 2
    k = int(np.argmin(np.hypot(*(check.last_poses[:, :2] - TRUE).T)))
    s_true, s_wrong = check.last_scores[k], check.last_scores[1 - k]
    gap = ((1 - s_wrong) ** 2 - (1 - s_true) ** 2) / (2 * 0.5 ** 2)
    d = log_w[4] - log_w[0]
    assert np.ptp(d[near_true]) < 1e-9 and np.ptp(d[~near_true]) < 1e-9
    assert np.isclose(d[near_true][0] - d[~near_true][0], gap) and gap > 0.05
    assert mass[4] > mass[0], mass                  # the teacher moved weight to the truth


def test_a_map_without_imagery_is_refused_with_the_rebuild_command(scene, tmp_path):
    ground, db, fmap, _ = scene
    bare = FieldMap(fmap.table, fmap.centre, fmap.bounds, fmap.identity)
    bare.save(tmp_path)
    old = FieldMap.load(tmp_path, fmap.bounds, field_identity(ground.field))
    assert old.aerial is None
    with pytest.raises(DatabaseError, match='holds no imagery.*rewag db field'):
        old.view_at(*TRUE, 0.0)
    # the check is on by default
    with pytest.raises(ConfigError, match='holds none.*rewag db field.*mode_check_modes: 0'):
        Localizer(LocalizerConfig(particles=10), ground, db, field_map=old)
    # without the check an old map still works
    Localizer(LocalizerConfig(particles=10, mode_check_modes=0), ground, db, field_map=old)
    with pytest.raises(ConfigError, match='mode_check_modes: 1'):
        LocalizerConfig(mode_check_modes=1)


def test_non_finite_teacher_scores_leave_the_weights_alone(scene):
    _, _, fmap, view = scene

    class Broken:
        """A teacher whose descriptors came out NaN (a broken frame or backbone)."""

        def teacher_descriptors(self, views):
            return np.full((len(views), 8), np.nan)

    check = ModeCheck(Broken(), fmap, modes=4, sigma=0.5, cell_m=60.0)
    xy, yaw = _two_modes()
    assert check.log_likelihood(view, xy, yaw, np.zeros(len(xy))) == 0.0
    assert check.last_scores.size == 2 and np.isnan(check.last_scores).all()


class _CountingField(WarpField):
    """A warp field that counts the views its teacher describes."""

    described = 0

    def teacher_columns(self, views):
        type(self).described += len(views)
        return super().teacher_columns(views)


def test_the_crop_the_frame_path_described_is_not_described_again(scene):
    ground, _, fmap, view = scene
    counting = _CountingField(ground.field.cfg, ground.field.backbone).eval()
    counting.load_state_dict(ground.field.state_dict())
    reuse = FieldGround(counting)
    other = fmap.view_at(*WRONG, 0.0)
    want = FieldGround(ground.field).teacher_descriptors(np.stack([view, other]))
    reuse.ground_base(view[None])                     # the frame: its crop is described once
    assert _CountingField.described == 1
    got = reuse.teacher_descriptors(np.stack([view, other]))
    assert _CountingField.described == 2              # only the warp was described again
    np.testing.assert_allclose(got, want, atol=1e-5)
    reuse.teacher_descriptors(np.stack([other, other]))   # not the last frame: both described
    assert _CountingField.described == 4


def test_a_narrower_camera_is_compared_only_where_it_saw(scene):
    from rewag_ros.model.preprocess import canonical_intrinsics, crop_coverage
    ground, _, _, view = scene
    cols = ground.field.cfg.columns
    assert crop_coverage((640, 480), None, ground.cfg, cols).all()
    # a 60° camera fills the middle 58 % of the 90° view: 10 of 16 strip centres
    w = 320
    K60 = np.array([[w / 2 / np.tan(np.radians(30)), 0, w / 2], [0, w / 2, 120], [0, 0, 1]])
    seen = crop_coverage((w, 240), K60, ground.cfg, cols)
    assert seen.tolist() == [False] * 3 + [True] * 10 + [False] * 3
    K120 = K60.copy()
    K120[0, 0] = w / 2 / np.tan(np.radians(60))
    assert crop_coverage((w, 240), K120, ground.cfg, cols).all()
    # the view of a 60° frame: its unseen columns are left out of both descriptors
    frame = np.ascontiguousarray(view[24:168, 54:202])            # the middle of the view
    K = canonical_intrinsics(ground.cfg)
    Kf = np.array([[K[0, 0], 0, frame.shape[1] / 2], [0, K[1, 1], frame.shape[0] / 2],
                   [0, 0, 1]])
    narrow = ground.prepare_ground(frame, Kf)
    saved = ground.field.projection.clone()       # the fixture's field is untrained (zeros)
    try:
        ground.field.projection.normal_(generator=torch.Generator().manual_seed(0))
        base = ground.ground_base(narrow[None])[0]                  # (columns, dims)
        every = ground.field.project(ground.field.teacher_columns(narrow[None]))[0]
    finally:
        ground.field.projection.copy_(saved)
    unseen = ~crop_coverage(frame.shape[1::-1], Kf, ground.cfg, cols)
    assert 4 <= unseen.sum() <= 8
    assert torch.all(every.abs().sum(1) > 0)
    assert torch.equal(base[torch.from_numpy(~unseen)], every[torch.from_numpy(~unseen)])
    assert torch.all(base[torch.from_numpy(unseen)] == 0)
    d = ground.teacher_descriptors(np.stack([narrow, view])).reshape(2, -1, cols)
    assert np.all(d[:, :, unseen] == 0) and np.all(np.abs(d[:, :, ~unseen]).sum(1) > 0)
    # a view the camera filled: every column counts
    full = ground.prepare_ground(view, K)
    assert ground._seen is None
    d = ground.teacher_descriptors(np.stack([full, view])).reshape(2, -1, cols)
    assert np.all(np.abs(d).sum(1) > 0)
