"""The field table: a warp field per cell, scored per pose as the filter can afford it."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch
from test_real_pairs import _cvusa  # the tiny CVUSA source folder
from test_warp_field import SIDE, _probe_field, _taps_with_square, _textured

from rewag_ros.base.errors import ConfigError, ModelError, ShapeError
from rewag_ros.cli.main import main as rewag
from rewag_ros.io.real_pairs import import_pairs
from rewag_ros.model import field_points
from rewag_ros.model.backbone import build_backbone
from rewag_ros.model.field_bands import aerial_dtype
from rewag_ros.model.field_table import FieldTable, FieldTableConfig, storage_dtype
from rewag_ros.model.score_kernel import gather_scores
from rewag_ros.model.warp_field import (
    WarpField,
    WarpFieldConfig,
    band_rays,
    field_image,
    save_field,
)


@pytest.fixture(scope='module')
def lite0():
    torch.set_num_threads(1)
    return build_backbone('efficientnet_lite0', pretrained=True)


def _columns(table, pose):
    d = table.descriptors(np.array([pose], np.float32))[0]
    return d.reshape(table.field_cfg.columns, table.field_cfg.dims)[:, 0]


def test_the_table_sees_what_lies_ahead_in_the_middle_columns():
    cfg = WarpFieldConfig()
    table = FieldTable.from_taps(_probe_field(cfg), _taps_with_square(0.0, 10.0), SIDE)
    north = _columns(table, (0.0, 0.0, 0.0))
    assert north[7:9].min() > 0 and north[[0, -1]].max() == 0   # 10 m ahead: the middle
    assert _columns(table, (0.0, 0.0, math.pi)).max() == 0       # behind the camera
    right = FieldTable.from_taps(_probe_field(cfg), _taps_with_square(8.0, 12.0, 3.0), SIDE)
    r = _columns(right, (0.0, 0.0, 0.0))
    assert r[8:].sum() > 0 and r[:8].max() == 0
    # the robot's camera height moves the ground rays: at half the field's 2.5 m every row
    # is seen half as far ahead (rows at 37, 12, 7, 5 m -> 18, 6, 4, 3 m)
    far = _taps_with_square(0.0, 12.0, 3.0)
    assert FieldTable.from_taps(_probe_field(cfg), far, SIDE).descriptors(
        np.zeros((1, 3), np.float32)).max() > 0
    low = FieldTable.from_taps(_probe_field(cfg), far, SIDE,
                               FieldTableConfig(camera_height_m=1.25))
    assert low.descriptors(np.zeros((1, 3), np.float32)).max() == 0 and low.margin < table.margin
    fwd, side, bearing = band_rays(cfg.view, 4, cfg.columns)
    assert fwd.shape == (4, cfg.columns) and np.all(np.diff(fwd[:, 0]) < 0)
    assert np.allclose(np.tan(bearing), side / fwd)


@pytest.fixture
def window_sums():
    """Score by the per-frame window product: exact sums (`field_points.window_only`)."""
    with field_points.window_only():
        yield


def test_scores_are_the_cosine_with_the_descriptors_and_exact_on_the_grid(lite0, window_sums):
    # the per-frame window product (`test_field_map_scale.py`: the per-pose gathers that
    # score spread clouds agree with it)
    torch.manual_seed(0)
    field = WarpField(WarpFieldConfig(hidden=16, dims=8, color=False), lite0)
    table = FieldTable(field, _textured(SIDE), FieldTableConfig(rows=3, norm_step_m=4.0,
                                                                norm_headings=8,
                                                                storage='float16'))
    rng = np.random.default_rng(0)
    poses = np.c_[rng.uniform(-30, 30, (50, 2)), rng.uniform(0, 2 * math.pi, 50)]
    g = torch.from_numpy(rng.normal(size=(16, 8)).astype(np.float32))
    want = table.descriptors(poses) @ (g.flatten() / g.norm()).numpy()
    assert np.allclose(table.scores(g, poses).numpy(), want, atol=1e-5)
    # on a grid pose the stored norm is the descriptor's own: an exact cosine
    grid = np.c_[rng.integers(-7, 8, (20, 2)) * 4.0, rng.integers(0, 8, 20) * math.pi / 4]
    assert np.allclose(np.linalg.norm(table.descriptors(grid), axis=1), 1.0, atol=1e-5)
    # the per-frame window and direction bins cover only what is in use: a compass-like
    # cloud (one bearing, a few degrees) reads 2-3 of the 8 bins, with the same scores
    assert np.allclose(table.scores(g, poses[:5]).numpy(), want[:5], atol=1e-5)
    compass = np.c_[poses[:, :2], 1.0 + rng.normal(0, 0.06, 50)]
    want = table.descriptors(compass) @ (g.flatten() / g.norm()).numpy()
    assert np.allclose(table.scores(g, compass).numpy(), want, atol=1e-5)
    # the window holds only the cells that the poses' headings reach, whichever way they
    # face, for tight clouds and for poses at (and clamped beyond) the aerial's edges
    half = SIDE * field.cfg.aerial_mpp / 2
    for heading in np.arange(8) * math.pi / 4 + 0.1:
        for spread, centre in ((1.0, (0.0, 0.0)), (1.0, (half, -half)), (half, (0.0, 0.0))):
            tight = np.c_[rng.normal(centre, spread, (30, 2)), rng.normal(heading, 0.05, 30)]
            ref = table.descriptors(tight) @ (g.flatten() / g.norm()).numpy()
            assert np.allclose(table.scores(g, tight).numpy(), ref, atol=1e-5)
    # bfloat16 storage (its per-frame product in bfloat16): the same scores to a few 1e-3
    bf = FieldTable(field, _textured(SIDE), FieldTableConfig(rows=3, norm_step_m=4.0,
                                                             norm_headings=8,
                                                             storage='bfloat16'))
    assert bf.z.dtype == torch.bfloat16 and table.z.dtype == torch.float16
    got = bf.scores(g, compass).numpy()
    assert np.abs(got - want).max() < 5e-3 and np.corrcoef(got, want)[0, 1] > 0.999
    # 'auto': bfloat16 where the CPU computes it natively, else the portable float16
    flags = Path('/proc/cpuinfo').read_text()
    native = 'avx512_bf16' in flags or 'amx_bf16' in flags
    assert storage_dtype('auto') == (torch.bfloat16 if native else torch.float16)
    # the tabulation's arithmetic (backbone and MLP): 'auto' likewise, else exact float32
    assert aerial_dtype('auto') == (torch.bfloat16 if native else torch.float32)
    f32 = FieldTable(field, _textured(SIDE), FieldTableConfig(
        rows=3, norm_step_m=4.0, norm_headings=8, aerial_precision='float32'))
    b16 = FieldTable(field, _textured(SIDE), FieldTableConfig(
        rows=3, norm_step_m=4.0, norm_headings=8, aerial_precision='bfloat16'))
    a, b = f32.scores(g, compass).numpy(), b16.scores(g, compass).numpy()
    assert not np.array_equal(a, b) and np.corrcoef(a, b)[0, 1] > 0.99
    with pytest.raises(ConfigError, match="valid: \\['auto', 'float32', 'bfloat16'\\]"):
        FieldTableConfig(aerial_precision='float16')


def test_the_norm_grid_by_slices_equals_the_pose_by_pose_norms(lite0, monkeypatch):
    from rewag_ros.model import field_norm
    torch.manual_seed(1)
    field = WarpField(WarpFieldConfig(hidden=16, dims=8, color=False), lite0)
    img = _textured(SIDE)
    taps = field.frozen(img)[0]
    paths = []
    for name in ('_by_slices', '_gathered'):          # record which paths each grid takes
        real = getattr(field_norm, name)
        monkeypatch.setattr(field_norm, name,
                            lambda *a, _f=real, _n=name: paths.append(_n) or _f(*a))
    # 4 m and 8 m steps lie on the 4 m cells (one and two cells): sliced; 3 m does not
    for step, sliced in ((4.0, True), (8.0, True), (3.0, False)):
        paths.clear()
        cfg = FieldTableConfig(rows=3, norm_step_m=step, norm_headings=8)
        table = FieldTable.from_taps(field, taps, SIDE, cfg)
        assert ('_by_slices' in paths) == sliced and '_gathered' in paths, (step, paths)
        n = table.norm_side
        ax = ((np.arange(n) - n // 2) * step).astype(np.float32)
        east, north = np.meshgrid(ax, -ax)                  # (n, n): row i north -ax[i]
        want = field_norm._gathered(table, east.ravel(), north.ravel(),
                                    (np.arange(8) * math.pi / 4).astype(np.float32))
        want = want.view(n, n, 8)
        assert table.norms.shape == (n, n, 8) and float((want > 0).float().mean()) > 0.5
        np.testing.assert_allclose(table.norms.numpy(), want.numpy(), rtol=1e-5, atol=0)


def test_poses_looking_off_the_aerial_keep_a_bounded_score(lite0):
    """Near an edge the grid pose's norm may be ~0 while the pose's own rays are not."""
    torch.manual_seed(0)
    field = WarpField(WarpFieldConfig(hidden=16, dims=8, color=False), lite0)
    table = FieldTable(field, _textured(SIDE), FieldTableConfig(rows=3, norm_headings=8))
    half = SIDE * field.cfg.aerial_mpp / 2
    rng = np.random.default_rng(0)
    poses = np.c_[rng.uniform(-half, half, 400), half - rng.uniform(0, 12, 400),
                  rng.normal(0, 0.2, 400)]                    # at the north edge, facing out
    g = torch.from_numpy(rng.normal(size=(16, 8)).astype(np.float32))
    assert table.floor > 0 and np.abs(table.scores(g, poses).numpy()).max() < 0.9
    table.floor = 1e-12                          # without the norm floor: not a cosine
    assert np.abs(table.scores(g, poses).numpy()).max() == 1.0   # (clamped)


def test_the_table_follows_the_field_it_tabulates(lite0):
    torch.manual_seed(0)
    field = WarpField(WarpFieldConfig(hidden=32, dims=16, color=False), lite0)
    with torch.no_grad():
        field.projection.copy_(torch.eye(112)[:, :16])
    img = _textured(SIDE, seed=3)
    table = FieldTable(field, img, FieldTableConfig(rows=8))
    rng = np.random.default_rng(1)
    poses = np.c_[rng.uniform(-25, 25, (40, 2)), rng.uniform(0, 2 * math.pi, 40)]
    exact = field.aerial_descriptors(img, poses)
    tab = table.descriptors(poses)
    tab /= np.linalg.norm(tab, axis=1, keepdims=True)
    same = np.sum(exact * tab, axis=1)
    other = np.sum(exact * np.roll(tab, 1, axis=0), axis=1)
    assert same.mean() > 0.8 and other.mean() < 0.5          # measured 0.90 and 0.06


def test_poses_are_read_at_their_cell_phase_heading_and_norm_as_defined(lite0):
    # `_locate` computes these with shifts and floor-subtraction for speed; the plain
    # definitions, in float64 where float32 rounding does not matter
    field = WarpField(WarpFieldConfig(hidden=16, color=False, dims=32), lite0)
    table = FieldTable(field, _textured(96))
    cfg, mpp, side = table.cfg, field.cfg.aerial_mpp, table.side
    rng = np.random.default_rng(3)
    half = side * mpp / 2
    cell = 8 * mpp
    poses = np.c_[rng.uniform(-half - 5, half + 5, (4000, 2)), rng.uniform(-9, 9, 4000)]
    poses[:3800, :2] *= 0.95 * half / (half + 5)                    # most inside the aerial
    # edges of cells and of phases, and headings far from the bin edges by < 1e-4 of a bin
    edges = (np.arange(-4, 5) * cell / cfg.phases)[:, None] + np.array([-1e-4, 0.0, 1e-4])
    poses = np.r_[poses, np.c_[edges.ravel(), -edges.ravel(),
                               (np.arange(27) + 0.3) * 2 * np.pi / cfg.headings]]
    poses = poses.astype(np.float32)
    cy, cx, b, a, hb, ni = (v.numpy().astype(np.int64) for v in table._locate(
        torch.from_numpy(poses)))
    p = poses.astype(np.float64)
    u = np.clip(side / 2 + p[:, 0] / mpp, 0, side - 1e-3) / 8
    v = np.clip(side / 2 - p[:, 1] / mpp, 0, side - 1e-3) / 8
    # float32 may round the exact edges either way; poses off the aerial are clamped to it
    ok = np.abs(u * cfg.phases - np.round(u * cfg.phases)) > 1e-3
    ok &= np.abs(v * cfg.phases - np.round(v * cfg.phases)) > 1e-3
    assert ok.sum() > 3700
    np.testing.assert_array_equal(cx[ok], np.floor(u[ok]) + table.margin)
    np.testing.assert_array_equal(cy[ok], np.floor(v[ok]) + table.margin)
    np.testing.assert_array_equal(a[ok], np.floor((u[ok] % 1) * cfg.phases))
    np.testing.assert_array_equal(b[ok], np.floor((v[ok] % 1) * cfg.phases))
    np.testing.assert_array_equal(hb, np.round(p[:, 2] % (2 * np.pi) / (2 * np.pi)
                                               * cfg.headings) % cfg.headings)
    n = table.norm_side
    i = np.clip(n // 2 - np.round(p[:, 1] / cfg.norm_step_m), 0, n - 1)
    j = np.clip(n // 2 + np.round(p[:, 0] / cfg.norm_step_m), 0, n - 1)
    k = np.round(p[:, 2] % (2 * np.pi) / (2 * np.pi) * cfg.norm_headings) % cfg.norm_headings
    tie = np.abs(np.abs(p[:, :2] / cfg.norm_step_m % 1) - 0.5).min(1) < 1e-4
    np.testing.assert_array_equal(ni[~tie], ((i * n + j) * cfg.norm_headings + k)[~tie])


def test_bad_tables_and_inputs_are_refused(lite0):
    img = _textured(64)
    with pytest.raises(ModelError, match='column_mix'):
        FieldTable(WarpField(WarpFieldConfig(hidden=16, column_mix=1, color=False), lite0), img)
    field = WarpField(WarpFieldConfig(hidden=16, color=False, dims=32), lite0)
    with pytest.raises(ConfigError, match='rows'):
        FieldTableConfig(rows=0)
    with pytest.raises(ConfigError, match='norm_step_m'):
        FieldTableConfig(norm_step_m=0.0)
    with pytest.raises(ConfigError, match=r"storage 'float32' unknown; valid: \['auto', "
                                          r"'float16', 'bfloat16'\]"):
        FieldTableConfig(storage='float32')
    with pytest.raises(ConfigError, match='phases 3: must be a power of two'):
        FieldTableConfig(phases=3)
    with pytest.raises(ShapeError, match='taps'):
        FieldTable.from_taps(field, torch.zeros(10, 8, 8), 64)
    table = FieldTable(field, img)
    with pytest.raises(ShapeError, match='poses'):
        table.scores(torch.zeros(16, 32), np.zeros((3, 2)))
    with pytest.raises(ShapeError, match='ground'):
        table.scores(torch.zeros(16, 31), np.zeros((3, 3)))
    g = torch.randn(16, 32)
    with pytest.raises(ShapeError, match=r'three \(P,\) columns, got shapes \[\(3,\), \(2,\)'):
        table.score_columns(g, np.zeros(3), np.zeros(2), np.zeros(3))
    with pytest.raises(ShapeError, match='finite'):
        table.score_columns(g, np.zeros(3), np.zeros(3), np.array([0.0, np.nan, 0.0]))
    assert table.scores(g, np.zeros((0, 3))).shape == (0,)
    with pytest.raises(ShapeError, match='gather_scores'):
        gather_scores(np.zeros(3, np.int32), np.zeros(2, np.int32), np.zeros((4, 8), np.int32),
                      np.zeros(9, np.float32), np.ones(3, np.float32), 1.0)


def test_eval_pairs_through_the_table(tmp_path, lite0, capsys):
    torch.manual_seed(0)
    field = WarpField(WarpFieldConfig(hidden=16), lite0)         # the defaults: colour
    with torch.no_grad():
        field.projection.copy_(torch.eye(112))
    w = save_field(field, tmp_path / 'f.safetensors')
    # random bands padded as when these rankings were pinned (centred): padded for CVUSA's
    # horizon, two random scores come so close that the basis's rounding flips one query
    import_pairs('cvusa', _cvusa(tmp_path / 'src', aerial=128), tmp_path / 'cv', 0.25,
                 horizon_deg=0.0)
    ev = tmp_path / 'ev'
    assert rewag(['eval-pairs', '--matcher', 'warp-field-table', '--weights', str(w),
                  '--table-rows', '2', '--data', str(tmp_path / 'cv'), '--headings', '0,180',
                  '--rerank', '0', '--out', str(ev)]) == 0
    m = json.loads((ev / 'metrics.json').read_text())
    assert (m['queries'], m['gallery'], m['matcher']) == (6, 3, 'warp-field-table')
    assert m['table']['rows'] == 2 and 0.0 <= m['pose_acc'] <= 1.0
    assert 'warp-field-table rewag (' in capsys.readouterr().out
    # every dim on the table's basis: a rotation of the field's space, the same ranking
    assert rewag(['eval-pairs', '--matcher', 'warp-field-table', '--weights', str(w),
                  '--table-rows', '2', '--data', str(tmp_path / 'cv'), '--headings', '0,180',
                  '--rerank', '0', '--basis-dims', '112', '--out', str(tmp_path / 'b')]) == 0
    b = json.loads((tmp_path / 'b' / 'metrics.json').read_text())
    assert b['table']['basis_dims'] == 112
    assert (b['r@1'], b['median_rank'], b['pose_acc']) == (m['r@1'], m['median_rank'],
                                                           m['pose_acc'])
    # the pose masks: CVUSA's camera stands at the aerial's centre, so masking the position
    # ranks alike; the pose test cannot tell two positions apart then (ties: 0.5)
    for variant in ('heading_only', 'wag'):
        out = tmp_path / variant
        assert rewag(['eval-pairs', '--matcher', 'warp-field-table', '--weights', str(w),
                      '--table-rows', '2', '--data', str(tmp_path / 'cv'), '--headings',
                      '0,180', '--variant', variant, '--rerank', '0', '--out', str(out)]) == 0
        v = json.loads((out / 'metrics.json').read_text())
        assert v['eval_variant'] == variant and v['pose_acc'] == 0.5
        if variant == 'heading_only':
            assert (v['r@1'], v['median_rank']) == (m['r@1'], m['median_rank'])
    assert m['eval_variant'] == 'rewag'
    # a moved tile centre: the masks read from it, the true pose's reading is unchanged
    moved = {}
    for variant in ('rewag', 'heading_only'):
        out = tmp_path / f'moved_{variant}'
        assert rewag(['eval-pairs', '--matcher', 'warp-field-table', '--weights', str(w),
                      '--table-rows', '2', '--data', str(tmp_path / 'cv'), '--headings',
                      '0,180', '--variant', variant, '--rerank', '0', '--tile-offset-m', '20',
                      '--out', str(out)]) == 0
        moved[variant] = json.loads((out / 'metrics.json').read_text())
    keys = ('r@1', 'median_rank', 'pose_acc', 'mean_sim_positive', 'mean_sim_negative')
    assert all(moved['rewag'][k] == m[k] for k in keys) and moved['rewag']['tile_offset_m'] == 20
    centred = json.loads((tmp_path / 'heading_only' / 'metrics.json').read_text())
    assert moved['heading_only']['mean_sim_positive'] != centred['mean_sim_positive']
    from rewag_ros.evaluation import view_warp_pairs as vwp
    from rewag_ros.evaluation.warp_field_pairs import (
        _FieldGallery,
        _FieldMatcher,
        _TableGallery,
    )
    seen = []

    class Spy(_TableGallery):
        def descriptors(self, tiles, east, north, bearing_deg):
            seen.append((*self.reference, east, north))
            return super().descriptors(tiles, east, north, bearing_deg)

    vwp.evaluate(tmp_path / 'cv', tmp_path / 'spy', field.cfg.view, headings=[0.0],
                 matcher=_FieldMatcher(field), progress=False, tile_offset_m=20.0,
                 gallery_factory=lambda mt, t, mp: Spy(mt, t, mp, FieldTableConfig(rows=2),
                                                       'heading_only'))
    seen = np.array(seen)                 # (calls, 4): reference east, north; pose east, north
    true = seen[np.all(seen[:, 2:] == 0.0, axis=1)]     # the true poses (not the 30 m test's)
    assert len(true) >= 3 and np.all(np.abs(true[:, :2]) <= 20.0) and np.ptp(true[:, 0]) > 1.0
    with pytest.raises(ConfigError, match='no pose mask'):
        vwp.evaluate(tmp_path / 'cv', tmp_path / 'vw', field.cfg.view, headings=[0.0],
                     progress=False, tile_offset_m=20.0,
                     matcher=_FieldMatcher(field), gallery_factory=_FieldGallery)
    # one pose: the table's own descriptor, over its grid norm as the filter scores it
    aerial = np.random.default_rng(0).integers(0, 255, (128, 128, 3), dtype=np.uint8)
    gal = _TableGallery(_FieldMatcher(field), [aerial], [0.5], FieldTableConfig(rows=2))
    want = FieldTable(field, field_image(aerial, 0.5, field.cfg.aerial_mpp, field.cfg.color),
                      FieldTableConfig(rows=2)).descriptors(np.array([[3.0, -2.0, 0.7]],
                                                                     np.float32))[0]
    assert np.array_equal(gal.descriptors([0], 3.0, -2.0, math.degrees(0.7)), want[None])
    for bad in (['--matcher', 'warp-field', '--table-rows', '2'],
                ['--matcher', 'warp-field-table', '--table-rows', '0'],
                ['--matcher', 'warp-field-table', '--basis-dims', '2000'],
                ['--matcher', 'warp-field', '--variant', 'wag'],
                ['--matcher', 'warp-field-table', '--rerank', '-1'],
                ['--matcher', 'warp-field', '--basis-dims', '8'],
                ['--matcher', 'warp-field', '--tile-offset-m', '5'],
                ['--matcher', 'warp-field-table', '--tile-offset-m', '-1']):
        with pytest.raises(SystemExit):
            rewag(['eval-pairs', *bad, '--weights', str(w), '--data', str(tmp_path / 'cv'),
                   '--out', str(tmp_path / 'x')])


def test_eval_pairs_cascade_reorders_the_tables_best_by_the_teacher(tmp_path, lite0):
    from rewag_ros.evaluation import view_warp_pairs as vwp
    from rewag_ros.model.view_warp import ViewWarpMatcher
    torch.manual_seed(0)
    field = WarpField(WarpFieldConfig(hidden=16), lite0)
    with torch.no_grad():
        field.projection.copy_(torch.eye(112))
    w = save_field(field, tmp_path / 'f.safetensors')
    import_pairs('cvusa', _cvusa(tmp_path / 'src', aerial=128), tmp_path / 'cv', 0.25)
    runs = {}
    for k in (0, 1, 3):
        out = tmp_path / f'ev{k}'
        assert rewag(['eval-pairs', '--matcher', 'warp-field-table', '--weights', str(w),
                      '--data', str(tmp_path / 'cv'), '--headings', '0,180', '--out', str(out),
                      '--rerank', str(k)]) == 0
        runs[k] = json.loads((out / 'metrics.json').read_text())
    # the teacher alone: the view-warp matcher on the field's backbone, aerials resampled to
    # the field's aerial_mpp in colour (as a field map stores them)
    cfg = field.cfg

    def stored(matcher, tiles, mpp):
        return vwp.WarpedGallery(matcher, [field_image(t, m, cfg.aerial_mpp, True)
                                           for t, m in zip(tiles, mpp)],
                                 [cfg.aerial_mpp] * len(tiles))
    teacher = json.loads(vwp.evaluate(
        tmp_path / 'cv', tmp_path / 'evt', cfg.view, headings=[0.0, 180.0], progress=False,
        matcher=ViewWarpMatcher(cfg.view, backbone=field.backbone),
        gallery_factory=stored).read_text())
    keys = ('r@1', 'r@5', 'median_rank', 'hit_rate')
    # K = all 3 aerials: the teacher's ranking; K = 1: the table's ranking, the teacher's poses
    assert all(runs[3][k] == teacher[k] for k in keys + ('pose_acc',)), (runs[3], teacher)
    assert all(runs[1][k] == runs[0][k] for k in keys), [(runs[1][k], runs[0][k]) for k in keys]
    assert runs[0]['hit_rate'] == runs[0]['r@1']          # no ties in the table's scores
    assert runs[1]['pose_acc'] == teacher['pose_acc']
    assert (runs[3]['matcher'], runs[3]['rerank']) == ('warp-field-table+teacher@3', 3)
    # the masks mask the teacher too: CVUSA's camera stands at the aerial's centre, so
    # heading_only ranks as rewag and cannot pass the pose test; wag sees no heading
    masked = {}
    for variant in ('heading_only', 'wag'):
        out = tmp_path / f'mask_{variant}'
        assert rewag(['eval-pairs', '--matcher', 'warp-field-table', '--weights', str(w),
                      '--data', str(tmp_path / 'cv'), '--headings', '0,180', '--out', str(out),
                      '--rerank', '3', '--variant', variant]) == 0
        masked[variant] = json.loads((out / 'metrics.json').read_text())
    ho = masked['heading_only']
    assert all(ho[k] == runs[3][k] for k in keys) and ho['pose_acc'] == 0.5
    assert masked['wag']['pose_acc'] == 0.5 and masked['wag']['eval_variant'] == 'wag'
    assert masked['wag']['mean_sim_positive'] != runs[3]['mean_sim_positive']
    with pytest.raises(SystemExit):
        rewag(['eval-pairs', '--matcher', 'warp-field', '--rerank', '2', '--weights', str(w),
               '--data', str(tmp_path / 'cv'), '--out', str(tmp_path / 'x')])


def test_eval_pairs_defaults_to_the_shipped_field_and_its_cascade(tmp_path, capsys):
    import argparse

    from rewag_ros.base.paths import default_paths
    from rewag_ros.cli.eval_pairs import DEFAULT_RERANK, resolve_matcher
    import_pairs('cvusa', _cvusa(tmp_path / 'src', aerial=128), tmp_path / 'cv', 0.25)
    out = tmp_path / 'ev'
    assert rewag(['eval-pairs', '--data', str(tmp_path / 'cv'), '--headings', '0',
                  '--out', str(out)]) == 0
    m = json.loads((out / 'metrics.json').read_text())
    shipped = default_paths()['field']
    assert m['weights'] == str(shipped) and m['rerank'] == DEFAULT_RERANK == 15
    assert m['matcher'] == f'warp-field-table+teacher@{DEFAULT_RERANK}' and m['queries'] == 3
    assert f'teacher re-ranks the best {DEFAULT_RERANK}' in capsys.readouterr().out
    # with --weights, auto follows the file: a warp field is tabulated, a network is a network
    for weights, want in ((shipped, 'warp-field-table'),
                          (default_paths()['model'], 'network')):
        ns = argparse.Namespace(matcher='auto', weights=str(weights))
        resolve_matcher(ns)
        assert ns.matcher == want


def test_bench_field_writes_its_medians(tmp_path, capsys):
    out = tmp_path / 'bench.json'
    assert rewag(['bench', 'field', '--particles', '2000', '--area-m', '160', '--repeats', '1',
                  '--subset', '8', '--out', str(out)]) == 0
    res = json.loads(out.read_text())
    assert res['particles'] == 2000 and res['table']['rows'] == 4
    assert set(res['scores_ms']) == {'12_tiles_240x180m', 'converged_sigma_20m',
                                     'uniform_whole_aerial',
                                     'uniform_whole_aerial_window_only'}
    assert all(v > 0 for v in res['scores_ms'].values())
    assert res['exact_ms_estimate'] > 0 and res['table_build_s'] > 0
    for parts in res['update_ms'].values():      # a whole Localizer update through a field map
        assert parts['update'] >= parts['similarity'] > 0 and parts['filter'] > 0
    # the mode check: four places cost a teacher pass, a converged cloud only the cells
    mc = res['mode_check_ms']
    assert mc['4_places'] > 5 * mc['converged'] > 0, mc
    assert mc['4_places_crop_undescribed'] > 5 * mc['converged'], mc
    assert 'field table, P = 2000' in capsys.readouterr().out


def test_a_table_on_a_basis_scores_as_the_full_one_at_full_rank_and_close_below(lite0,
                                                                                window_sums):
    torch.manual_seed(0)
    field = WarpField(WarpFieldConfig(hidden=16, dims=8, color=False), lite0)
    img = _textured(SIDE)
    kw = {'rows': 3, 'norm_headings': 8, 'storage': 'float16'}
    full = FieldTable(field, img, FieldTableConfig(**kw))
    rng = np.random.default_rng(0)
    poses = np.c_[rng.uniform(-30, 30, (200, 2)), rng.uniform(0, 2 * math.pi, 200)]
    g = torch.from_numpy(rng.normal(size=(16, 8)).astype(np.float32))
    want = full.scores(g, poses).numpy()
    # all 8 directions: a rotation of the field's space, the same cosines
    rot = FieldTable(field, img, FieldTableConfig(basis_dims=8, **kw))
    assert rot.basis.shape == (8, 8) and rot.z.shape[-1] == 8
    assert np.allclose(rot.scores(g, poses).numpy(), want, atol=2e-3)
    # the first 4 (half the table): scores that follow the full ones, in the table's space
    half = FieldTable(field, img, FieldTableConfig(basis_dims=4, **kw))
    assert half.z.shape[-1] == 4 and half.z.numel() * 2 == full.z.numel()
    got = half.scores(g, poses).numpy()
    assert np.corrcoef(got, want)[0, 1] > 0.8, np.corrcoef(got, want)[0, 1]
    on = (g @ half.basis).flatten()
    assert np.allclose(got, half.descriptors(poses) @ (on / on.norm()).numpy(), atol=1e-5)
    # the basis is orthonormal, and stored tables rebuild only with a basis of their shape
    assert np.allclose(half.basis.T @ half.basis, np.eye(4), atol=1e-5)
    cfg = FieldTableConfig(basis_dims=4, **kw)
    again = FieldTable.from_arrays(field.cfg, SIDE, half.z, half.norms, cfg, half.basis)
    assert np.array_equal(again.scores(g, poses).numpy(), got)
    for basis in (None, half.basis[:, :3]):
        with pytest.raises(ShapeError, match='basis'):
            FieldTable.from_arrays(field.cfg, SIDE, half.z, half.norms, cfg, basis)
    with pytest.raises(ConfigError, match='exceeds'):
        FieldTable(field, img, FieldTableConfig(basis_dims=9, **kw))
