"""Field maps larger than memory: built by bands into their file, mapped, spread clouds read."""

from pathlib import Path

import numpy as np
import pytest
import torch
from safetensors.torch import load_file
from test_field_map import TABLE, PixelStripes
from test_filter_localizer import stripe_model_and_db
from test_warp_field import _textured

from rewag_ros.base.errors import DatabaseError
from rewag_ros.io.safetensors_file import SafetensorsWriter, open_mapped
from rewag_ros.maps.field_map import FILE_NAME, FieldMap, FieldMapConfig
from rewag_ros.model import field_bands, field_norm, field_points
from rewag_ros.model.backbone import build_backbone
from rewag_ros.model.field_table import FieldTable, FieldTableConfig
from rewag_ros.model.warp_field import WarpField, WarpFieldConfig


@pytest.fixture(scope='module')
def lite0():
    torch.set_num_threads(1)
    return build_backbone('efficientnet_lite0', pretrained=True)


def _field(lite0, color=False, seed=0):
    torch.manual_seed(seed)
    return WarpField(WarpFieldConfig(hidden=16, dims=8, color=color), lite0).eval()


# ---- the file format ------------------------------------------------------------------------
def test_a_file_written_in_place_is_a_safetensors_file_read_back_mapped(tmp_path):
    path = tmp_path / 'm.safetensors'
    specs = {'z': (torch.float16, (6, 5, 3)), 'norms': (torch.float32, (4,)),
             'aerial': (torch.uint8, (2, 2, 3)), 'b': (torch.bfloat16, (2,))}
    with SafetensorsWriter(path, specs, {'k': 'v'}) as w:
        w.tensor('z')[2:4] = 1.5                 # a band at a time, as a map is built
        w.tensor('norms')[:] = torch.arange(4.0)
        w.tensor('aerial')[1, 1] = 9
        w.tensor('b')[:] = 0.75
        assert not path.exists()                # only a complete file takes the name
        w.commit()
    assert not path.with_name(path.name + '.partial').exists()
    ref = load_file(str(path))                  # the safetensors package reads it
    meta, mapped = open_mapped(path)
    assert meta == {'k': 'v'} and set(mapped) == set(specs)
    for k, (dt, shape) in specs.items():
        assert mapped[k].dtype == dt and tuple(mapped[k].shape) == shape
        assert torch.equal(mapped[k], ref[k])
    assert float(mapped['z'].float().sum()) == 1.5 * 2 * 15
    # copy-on-write: writing to a mapped tensor leaves the file as it was
    mapped['norms'][0] = 100.0
    assert float(load_file(str(path))['norms'][0]) == 0.0


def test_a_failed_write_leaves_nothing_and_broken_files_are_named(tmp_path):
    path = tmp_path / 'm.safetensors'
    with pytest.raises(RuntimeError), \
            SafetensorsWriter(path, {'z': (torch.float32, (4,))}, {}) as w:
        w.tensor('z')[:] = 1.0
        raise RuntimeError('the imagery ran out')
    assert list(tmp_path.iterdir()) == []
    with SafetensorsWriter(path, {'z': (torch.float32, (4,)), 'y': (torch.float32, (2,))},
                           {}) as w:
        w.commit()
    good = path.read_bytes()
    for bad, why in ((good[:-4], 'does not match'), (b'\x05' + b'\0' * 7 + b'{"a":', 'JSON'),
                     (b'\xff' * 16, 'header length'), (good + b'\0' * 8, 'tile the data')):
        path.write_bytes(bad)
        with pytest.raises(ValueError, match=why):
            open_mapped(path)


# ---- building by bands ------------------------------------------------------------------------
def test_bands_give_the_numbers_of_one_backbone_pass(lite0):
    field = _field(lite0)
    img = _textured(200)                                        # padded to 208 px: 26 cells
    m = 3
    want = FieldTable.from_taps(field, field.frozen(img, 64, 16)[0], 200, TABLE)
    z = torch.zeros(26 + 2 * m, 26 + 2 * m, 8, 8, dtype=want.z.dtype)
    # four bands of 64 px (the last one 16 px and edge-padded), each in tiles with 16 px halo
    bands = field_bands.image_bands(field, img, tile_px=64, halo_px=16)
    assert bands[:3] == (26, 26, 8)
    # the MLP in the table config's arithmetic, as `from_taps` runs it
    assert field_bands.tabulate(field, bands, z, m, dtype=field_bands.aerial_dtype(
        TABLE.aerial_precision)) is None
    w = want.margin
    assert torch.equal(z[m:m + 26, m:m + 26], want.z[w:w + 26, w:w + 26])
    assert float(z.abs().sum()) > 0 and float(z[:m].abs().sum()) == 0


def test_a_basis_fitted_on_sampled_bands_is_orthonormal_and_keeps_the_scores(lite0):
    field = _field(lite0)
    img = _textured(256, seed=3)
    cfg = FieldTableConfig(rows=3, norm_headings=8, basis_dims=6)
    # the full field on the same tiles (64 px, 16 px halo) as the bands below
    full = FieldTable.from_taps(field, field.frozen(img, 64, 16)[0], 256,
                                FieldTableConfig(rows=3, norm_headings=8))
    m = full.margin
    z = torch.zeros(32 + 2 * m, 32 + 2 * m, 8, 6, dtype=full.z.dtype)
    basis = field_bands.tabulate(field, field_bands.image_bands(field, img, 64, 16), z, m, 6,
                                 dtype=field_bands.aerial_dtype(cfg.aerial_precision))
    assert basis.shape == (8, 6)
    np.testing.assert_allclose((basis.T @ basis).numpy(), np.eye(6), atol=1e-5)
    # the same projection as the full field's vectors, so its scores follow the full ones
    proj = (full.z.float() @ basis).to(z.dtype)
    assert float((proj.float() - z.float()).abs().max()) < 5e-3 * float(z.float().abs().max())
    table = FieldTable.from_arrays(field.cfg, 256, z, torch.ones(full.norms.shape), cfg, basis)
    table.norms = field_norm.norm_grid(table)
    table._norm_floor()
    rng = np.random.default_rng(0)
    poses = np.c_[rng.uniform(-40, 40, (300, 2)), rng.uniform(-3, 3, 300)].astype(np.float32)
    g = torch.from_numpy(rng.normal(size=(16, 8)).astype(np.float32))
    a, b = full.scores(g, poses).numpy(), table.scores(g, poses).numpy()
    assert np.corrcoef(a, b)[0, 1] > 0.95


def test_the_norm_grid_by_bands_is_the_grid_in_one_band(lite0, monkeypatch):
    field = _field(lite0)
    img = _textured(256, seed=1)
    one = FieldTable(field, img, TABLE)
    n, w, d = one.norm_side, one.z.shape[1], one.z.shape[-1]
    assert n * n * d * 4 < field_norm._SUMS_BYTES                       # one band
    monkeypatch.setattr(field_norm, '_SUMS_BYTES', 5 * 4 * n * d)      # 7 bands of 5 grid rows
    span = int(one.off_y.max() - one.off_y.min())
    # the bins' planes converted once for all 7 bands, for 2 bands each (4 planes), per band
    for plane_bytes in (field_norm._PLANE_BYTES, (10 + span) * 4 * w * d, 1):
        monkeypatch.setattr(field_norm, '_PLANE_BYTES', plane_bytes)
        banded = FieldTable(field, img, TABLE)
        assert torch.equal(one.z, banded.z) and torch.equal(one.norms, banded.norms)


# ---- scoring a spread cloud ------------------------------------------------------------------
def test_a_spread_cloud_is_scored_by_gathering_its_ray_points_as_the_window_does(
        lite0, monkeypatch):
    field = _field(lite0)
    img = _textured(400, seed=2)
    table = FieldTable(field, img, FieldTableConfig(rows=3, norm_headings=8, storage='float16'))
    rng = np.random.default_rng(4)
    g = torch.from_numpy(rng.normal(size=(16, 8)).astype(np.float32))
    paths = []
    real = field_points.point_scores
    monkeypatch.setattr('rewag_ros.model.field_table.point_scores',
                        lambda *a: paths.append('points') or real(*a))
    tight = np.c_[rng.normal(0, 3, (500, 2)), rng.normal(0.5, 0.05, 500)].astype(np.float32)
    spread = np.c_[rng.uniform(-95, 95, (20, 2)), rng.uniform(-3, 3, 20)].astype(np.float32)
    table.scores(g, tight)
    assert paths == []                                     # a tight cloud: the window
    table.scores(g, spread)
    assert paths == ['points']                             # 20 poses over the whole map
    bf = FieldTable(field, img, FieldTableConfig(rows=3, norm_headings=8, storage='bfloat16'))
    for poses in (tight, spread):
        desc = table.descriptors(poses) @ (g.flatten() / g.norm()).numpy()
        monkeypatch.setattr(field_points, 'WINDOW_SPEEDUP', 1e12)
        want = table.scores(g, poses).numpy()
        monkeypatch.setattr(field_points, 'WINDOW_SPEEDUP', 0.0)
        got = table.scores(g, poses).numpy()
        assert np.abs(got).max() > 0.05
        # the same sums, each pose's columns summed in 16 bits: within 1e-4 in float16, a
        # few 1e-3 in bfloat16 storage (as its window product)
        np.testing.assert_allclose(got, want, atol=1e-4)
        np.testing.assert_allclose(got, desc, atol=1e-4)
        np.testing.assert_allclose(bf.scores(g, poses).numpy(), desc, atol=5e-3)


# ---- the field map in its file ---------------------------------------------------------------
def _maps_file(path: Path) -> bool:
    return str(path.resolve()) in Path('/proc/self/maps').read_text()


def test_a_map_built_into_its_file_is_the_map_built_in_memory_and_is_mapped(tmp_path, lite0):
    field = _field(lite0, color=True)
    _, db = stripe_model_and_db(tmp_path / 'db')
    cfg = FieldMapConfig(table=TABLE)
    mem = FieldMap.build(field, PixelStripes(), db.bounds, cfg)
    filed = FieldMap.build(field, PixelStripes(), db.bounds, cfg, db.path, progress=True)
    path = db.path / FILE_NAME
    assert path.is_file() and not path.with_name(path.name + '.partial').exists()
    assert (db.path / 'field_map.yaml').is_file() and _maps_file(path)
    assert torch.equal(filed.table.z, mem.table.z)
    assert torch.equal(filed.table.norms, mem.table.norms)
    assert np.array_equal(filed.aerial, mem.aerial)
    loaded = FieldMap.load(db.path, db.bounds, mem.identity)
    xy = np.c_[np.linspace(10, 230, 50), np.linspace(5, 175, 50)]
    g = torch.from_numpy(np.random.default_rng(0).normal(size=(16, 8)).astype(np.float32))
    np.testing.assert_array_equal(loaded.similarity(g, xy, 0.3), mem.similarity(g, xy, 0.3))
    # and the file is the one `save` writes from memory
    mem.save(tmp_path, cfg)
    a, b = load_file(str(tmp_path / FILE_NAME)), load_file(str(path))
    assert set(a) == set(b) and all(torch.equal(a[k], b[k]) for k in a)


def test_a_map_that_does_not_fit_the_disk_or_fails_midway_leaves_nothing(
        tmp_path, lite0, monkeypatch):
    import shutil
    from collections import namedtuple
    field = _field(lite0, color=True)
    _, db = stripe_model_and_db(tmp_path / 'db')
    before = sorted(p.name for p in db.path.iterdir())
    usage = namedtuple('usage', 'total used free')
    monkeypatch.setattr(shutil, 'disk_usage', lambda p: usage(10 ** 9, 10 ** 9, 10 ** 6))
    with pytest.raises(DatabaseError, match=r'GB needed in .* GB free'):
        FieldMap.build(field, PixelStripes(), db.bounds, FieldMapConfig(table=TABLE), db.path)
    monkeypatch.undo()

    class Failing(PixelStripes):
        def render_satellite(self, *a):
            raise OSError('the imagery became unreadable')
    with pytest.raises(OSError, match='unreadable'):
        FieldMap.build(field, Failing(), db.bounds, FieldMapConfig(table=TABLE), db.path)
    assert sorted(p.name for p in db.path.iterdir()) == before


def test_the_mode_checks_warp_reads_only_the_imagery_around_the_pose(tmp_path, lite0):
    from rewag_ros.model.view_warp import aerial_view, view_reach_m
    field = _field(lite0, color=True)
    _, db = stripe_model_and_db(tmp_path / 'db')
    # a camera 0.3 m up sees 36 m far: a window of 148 px of the 480 px imagery
    table = FieldTableConfig(rows=3, norm_headings=8, camera_height_m=0.3)
    fmap = FieldMap.build(field, PixelStripes(), db.bounds, FieldMapConfig(table=table))
    view = fmap.table.view
    assert 30 < view_reach_m(view) < 40
    for x, y, yaw in ((120.0, 90.0, 0.3), (5.0, 170.0, 2.0), (238.0, -25.0, -1.0),
                      (200.3, 12.7, 1.1), (-40.0, 90.0, 0.0)):  # the last one off the imagery
        e, n, h = fmap.field_poses([[x, y]], [yaw])[0]
        want = aerial_view(fmap.aerial, 0.5, view, float(e), float(n), float(h)).astype(int)
        got = fmap.view_at(x, y, yaw).astype(int)
        # the same warp; only the coordinates' float32 rounding, shifted by the window's
        # corner, moves a few samples by one level
        diff = np.abs(got - want)
        assert diff.max() <= 1 and (diff > 0).mean() < 1e-3, (x, y, diff.max())
        assert (got != view.fill_value).mean() > 0.3 or x < 0


def test_the_imagery_renders_the_same_in_forked_workers():
    from rewag_ros.maps.field_map import _render
    one = _render(PixelStripes(), 0.0, 210.0, 0.5, 700, block=128)
    two = _render(PixelStripes(), 0.0, 210.0, 0.5, 700, block=128, workers=2)
    assert one.shape == (700, 700, 3) and np.array_equal(one, two)


def test_bench_field_times_a_stored_map_each_way(tmp_path, lite0, capsys):
    import json

    from rewag_ros.cli.main import main as rewag
    _, db = stripe_model_and_db(tmp_path / 'db')
    FieldMap.build(_field(lite0, color=True), PixelStripes(), db.bounds,
                   FieldMapConfig(table=TABLE), db.path)
    out = tmp_path / 'bench.json'
    assert rewag(['bench', 'field', '--db', str(db.path), '--particles', '500', '--repeats',
                  '1', '--out', str(out)]) == 0
    res = json.loads(out.read_text())
    assert res['load_s'] > 0 and res['particles'] == 500
    assert set(res['scores_ms']) == {'uniform_whole_map', 'sigma_900m', 'converged_sigma_20m',
                                     'uniform_whole_map_window_only', 'sigma_900m_window_only'}
    assert all(v > 0 for v in res['scores_ms'].values())
    assert 'opened in' in capsys.readouterr().out
