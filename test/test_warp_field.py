"""The warp field: ray sampling geometry, direction bins, weights round trip, distillation."""

import json
import math

import numpy as np
import pytest
import rasterio
import torch
import yaml
from rasterio.transform import from_origin
from test_real_pairs import _cvusa  # the tiny CVUSA source folder

from rewag_ros.base.errors import ConfigError, DataError, ModelError, ShapeError
from rewag_ros.cli.main import main as rewag
from rewag_ros.io.real_pairs import import_pairs
from rewag_ros.model.backbone import build_backbone
from rewag_ros.model.warp_field import (
    FROZEN_CHANNELS,
    WarpField,
    WarpFieldConfig,
    load_field,
    ray_geometry,
    save_field,
)
from rewag_ros.train.warp_field_trainer import DistillConfig, WarpFieldTrainer

MPP = 0.5
SIDE = 160                      # 80 m x 80 m aerial


@pytest.fixture(scope='module')
def lite0():
    torch.set_num_threads(1)
    return build_backbone('efficientnet_lite0', pretrained=True)


def _probe_field(cfg: WarpFieldConfig, bias_per_bin: bool = False) -> WarpField:
    """Build a field whose MLP copies frozen channel 0 to every output (or gives the bin)."""
    f = WarpField(cfg)
    lin = [m for m in f.mlp if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for m in lin:
            m.weight.zero_()
            m.bias.zero_()
        if bias_per_bin:
            lin[-1].bias.copy_(torch.arange(cfg.directions).repeat_interleave(cfg.dims).float())
        else:
            lin[0].weight[0, 0] = 1.0
            lin[1].weight[0, 0] = 1.0
            lin[2].weight[:, 0] = 1.0
    return f


def _taps_with_square(east_m: float, north_m: float, half_m: float = 4.0):
    """Frozen-feature map (stride 8) of an aerial of SIDE px: channel 0 = 1 on one square."""
    cells = SIDE // 8
    taps = torch.zeros(FROZEN_CHANNELS, cells, cells)
    for i in range(cells):
        for j in range(cells):
            e = ((j + 0.5) * 8 - SIDE / 2) * MPP
            n = (SIDE / 2 - (i + 0.5) * 8) * MPP
            if abs(e - east_m) <= half_m and abs(n - north_m) <= half_m:
                taps[0, i, j] = 1.0
    return taps


def _cols(field, taps, heading, side=SIDE):
    z = field.columns(taps, side, side, torch.zeros(1), torch.zeros(1),
                      torch.tensor([heading], dtype=torch.float32))
    return z[0, :, 0].detach()                                   # (columns,)


def test_rays_see_what_lies_ahead_in_the_middle_columns():
    cfg = WarpFieldConfig()
    field = _probe_field(cfg)
    taps = _taps_with_square(0.0, 10.0)                          # 10 m north
    north = _cols(field, taps, 0.0)
    assert north[7:9].min() > 0 and north[7:9].min() > 2 * north[[0, -1]].max()
    assert torch.allclose(north, north.flip(0), atol=1e-6)      # centred: left = right
    assert _cols(field, taps, math.pi).max() == 0                # behind the camera
    east = _cols(field, _taps_with_square(10.0, 0.0), math.pi / 2)
    assert torch.allclose(east, north, atol=1e-6)                # the same scene, turned
    # 6 m east of the camera and 10 m north: on the right when looking north
    right = _cols(field, _taps_with_square(6.0, 10.0, 2.0), 0.0)
    assert right[8:].sum() > 0 and right[:8].max() == 0


def test_ray_geometry_is_the_flat_ground_of_the_view():
    cfg = WarpFieldConfig()
    fwd, right, bearing = ray_geometry(cfg)
    assert fwd.shape == right.shape == bearing.shape == (cfg.rows, 4 * cfg.columns)
    v = cfg.view
    # the nearest sampled row is just above band_bottom_frac of the view
    below = v.height_px * v.band_bottom_frac - v.height_px / 2
    assert fwd.min() > v.camera_height_m * v.focal_px / below
    assert np.all(np.diff(fwd[:, 0]) < 0)                        # lower rows are nearer
    assert np.allclose(np.tan(bearing), right / fwd)
    assert abs(bearing).max() < math.radians(v.hfov_deg) / 2


def test_direction_bins_follow_the_bearing_of_each_ray():
    cfg = WarpFieldConfig()
    field = _probe_field(cfg, bias_per_bin=True)
    side = 512                                                   # every ray inside (+-128 m)
    cols = _cols(field, torch.zeros(FROZEN_CHANNELS, side // 8, side // 8), math.pi / 2, side)
    # facing east is bin 2 of 8; a ray's bin moves by its bearing offset (8 bins per turn)
    _, _, bearing = ray_geometry(cfg)
    want = 2.0 + bearing.reshape(cfg.rows, cfg.columns, 4).mean(axis=(0, 2)) * 4 / math.pi
    assert np.allclose(cols.numpy(), want, atol=1e-5)
    assert cols[0] < 1.2 and cols[-1] > 2.8


def test_bad_inputs_are_refused(lite0):
    field = WarpField(WarpFieldConfig(), lite0)
    with pytest.raises(ShapeError, match='square'):
        field.frozen(np.zeros((40, 50), np.uint8))
    with pytest.raises(ShapeError, match='poses'):
        field.aerial_descriptors(np.zeros((64, 64), np.uint8), np.zeros((2, 2)))
    with pytest.raises(ShapeError, match='views'):
        field.ground_descriptors(np.zeros((1, 10, 10, 3), np.uint8))


def _textured(side: int, seed: int = 0) -> np.ndarray:
    """Draw a gray aerial with blobs and a road, enough for the teacher to tell poses apart."""
    import cv2
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.integers(0, 255, (side, side)).astype(np.uint8), (0, 0), 6)
    img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX)
    cv2.line(img, (0, side // 3), (side, side // 2), 230, 6)
    return img


def test_distil_save_load_and_eval_pairs(tmp_path, lite0, capsys):
    cfg = DistillConfig(samples=96, epochs=2, batch=16, val_fraction=0.2,
                        field=WarpFieldConfig(hidden=32, color=False, dims=32))
    out = tmp_path / 'wf.safetensors'
    last = WarpFieldTrainer(cfg, lite0, progress=False).run([_textured(SIDE)], out)
    for suffix in ('.yaml', '.log.json', '.curve.png'):
        assert out.with_suffix(suffix).is_file()
    assert np.isfinite(last['loss']) and 0 < last['val_poses'] <= 96
    log = json.loads(out.with_suffix('.log.json').read_text())
    assert [r['epoch'] for r in log] == [1, 2]
    field = load_field(out, lite0)
    p = field.projection
    assert torch.allclose(p.T @ p, torch.eye(p.shape[1]), atol=1e-4)   # orthonormal columns
    poses = np.array([[0.0, 0.0, 0.0], [5.0, -3.0, 1.0]])
    trained = WarpFieldTrainer(cfg, lite0, progress=False).model
    trained.load_state_dict(field.state_dict())
    a = field.aerial_descriptors(_textured(SIDE), poses)
    assert a.shape == (2, cfg.field.columns * cfg.field.dims)
    assert np.allclose(a, trained.eval().aerial_descriptors(_textured(SIDE), poses), atol=1e-6)
    assert np.allclose(np.linalg.norm(a, axis=1), 1.0, atol=1e-5)

    import_pairs('cvusa', _cvusa(tmp_path / 'src', aerial=128), tmp_path / 'cv', 0.25)
    ev = tmp_path / 'ev'
    assert rewag(['eval-pairs', '--matcher', 'warp-field', '--weights', str(out), '--data',
                  str(tmp_path / 'cv'), '--headings', '0,180', '--out', str(ev)]) == 0
    m = json.loads((ev / 'metrics.json').read_text())
    assert (m['queries'], m['gallery'], m['matcher']) == (6, 3, 'warp-field')
    assert m['weights'] == str(out)
    assert 0.0 <= m['pose_acc'] <= 1.0 and (ev / 'similarity_histogram.png').is_file()
    assert 'warp-field (' in capsys.readouterr().out


def test_a_heading_only_field_reads_its_tile_centre_and_is_kept_out_of_the_filter(
        tmp_path, lite0, capsys):
    from rewag_ros.base.errors import ConfigError, RegistryError
    from rewag_ros.model.field_ground import FieldGround
    cfg = DistillConfig(samples=64, epochs=1, batch=16, variant='heading_only',
                        field=WarpFieldConfig(hidden=16, color=False, dims=16))
    trainer = WarpFieldTrainer(cfg, lite0, progress=False)
    taps = {0: (trainer.model.frozen(_textured(SIDE)), SIDE)}
    # two poses in one 60 m tile at one heading read alike; the next tile east differs
    recs = np.array([[0, 5.0, 7.0, 1.0, 0], [0, 25.0, 50.0, 1.0, 0], [0, 70.0, 7.0, 1.0, 0]])
    with torch.no_grad():
        cols = trainer._predict(taps, recs)
    assert torch.equal(cols[0], cols[1]) and not torch.allclose(cols[0], cols[2])
    out = tmp_path / 'ho.safetensors'
    trainer.run([_textured(SIDE)], out)
    field = load_field(out, lite0)
    assert field.variant == 'heading_only'
    assert yaml.safe_load(out.with_suffix('.yaml').read_text())['variant'] == 'heading_only'
    with pytest.raises(ConfigError, match='ablation'):
        FieldGround(field)
    import_pairs('cvusa', _cvusa(tmp_path / 'src', aerial=128), tmp_path / 'cv', 0.25)
    ev = tmp_path / 'ev'
    assert rewag(['eval-pairs', '--weights', str(out), '--rerank', '0', '--data',
                  str(tmp_path / 'cv'), '--headings', '0', '--out', str(ev)]) == 0
    m = json.loads((ev / 'metrics.json').read_text())   # its own mask by default
    assert (m['eval_variant'], m['field_variant'], m['pose_acc']) == ('heading_only',
                                                                      'heading_only', 0.5)
    assert rewag(['eval-pairs', '--matcher', 'warp-field', '--weights', str(out), '--data',
                  str(tmp_path / 'cv'), '--headings', '0', '--out', str(tmp_path / 'x')]) == 1
    assert 'evaluate it with --matcher warp-field-table' in capsys.readouterr().err
    with pytest.raises(RegistryError, match='heading_only, rewag'):
        DistillConfig(variant='wag')


def test_weights_that_are_not_a_field_are_refused(tmp_path, lite0):
    with pytest.raises(ModelError, match='do not exist'):
        load_field(tmp_path / 'none.safetensors', lite0)
    (tmp_path / 'junk.safetensors').write_bytes(b'not a safetensors file')
    with pytest.raises(ModelError, match='not a readable'):
        load_field(tmp_path / 'junk.safetensors', lite0)
    from rewag_ros.model import build_model, save_model
    save_model(build_model(), tmp_path / 'net.safetensors')
    with pytest.raises(ModelError, match='not a warp field'):
        load_field(tmp_path / 'net.safetensors', lite0)
    field = WarpField(WarpFieldConfig(hidden=16), lite0)
    save_field(field, tmp_path / 'f.safetensors')
    from safetensors.torch import load_file, save_file
    state = load_file(tmp_path / 'f.safetensors')
    state.pop('mlp.0.weight')
    from safetensors import safe_open
    with safe_open(str(tmp_path / 'f.safetensors'), framework='pt') as f:
        meta = f.metadata()
    save_file(state, str(tmp_path / 'cut.safetensors'), metadata=meta)
    with pytest.raises(ModelError, match='missing'):
        load_field(tmp_path / 'cut.safetensors', lite0)


def test_a_field_stored_without_the_colour_key_loads_gray(tmp_path, lite0):
    from safetensors import safe_open
    from safetensors.torch import save_file
    path = save_field(WarpField(WarpFieldConfig(color=False, dims=32, hidden=16), lite0),
                      tmp_path / 'gray.safetensors')
    with safe_open(str(path), 'pt') as f:
        meta, state = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    stored = json.loads(meta['warp_field_config'])
    del stored['color']
    meta['warp_field_config'] = json.dumps(stored)
    save_file(state, str(tmp_path / 'old.safetensors'), metadata=meta)
    assert WarpFieldConfig().color                     # the defaults read colour
    field = load_field(tmp_path / 'old.safetensors', lite0)
    assert not field.cfg.color and field.cfg.dims == 32
    field.frozen(_textured(64))                        # takes a gray image


def _geotiff(path, side_px: int, mpp: float = 0.5, seed: int = 0):
    prof = {'driver': 'GTiff', 'width': side_px, 'height': side_px, 'count': 1,
            'dtype': 'uint8', 'crs': 'EPSG:32616',
            'transform': from_origin(740000.0, 3740000.0, mpp, mpp)}
    with rasterio.open(path, 'w', **prof) as ds:
        ds.write(_textured(side_px, seed)[None])
    return path


def test_cli_trains_from_a_geotiff_and_refuses_a_small_one(tmp_path, capsys):
    from safetensors.torch import load_file
    out = tmp_path / 'w' / 'wf.safetensors'
    (tmp_path / 'd.yaml').write_text('batch: 16\nfield:\n  hidden: 16\n')
    cache = tmp_path / 'teacher.npz'
    args = ['warp-field', 'train', '--imagery', str(_geotiff(tmp_path / 'a.tif', 170)),
            '--config', str(tmp_path / 'd.yaml'), '--samples', '64', '--epochs', '1',
            '--teacher-cache', str(cache), '--out', str(out)]
    assert rewag(args) == 0
    assert 'warp field ->' in capsys.readouterr().out
    first = load_file(out)
    stamp = cache.stat().st_mtime_ns
    assert rewag(args) == 0 and cache.stat().st_mtime_ns == stamp     # reused, not rewritten
    again = load_file(out)
    assert all(torch.equal(first[k], again[k]) for k in first)         # and deterministic
    assert rewag(args[:-2] + ['--seed', '3', '--out', str(out)]) == 0  # other poses: rewritten
    assert cache.stat().st_mtime_ns != stamp and 'recomputing' in capsys.readouterr().out
    saved = out.with_suffix('.yaml').read_text()
    assert 'samples: 64' in saved and 'hidden: 16' in saved and 'batch: 16' in saved
    assert rewag(['warp-field', 'train', '--imagery', str(_geotiff(tmp_path / 's.tif', 40)),
                  '--out', str(tmp_path / 's.safetensors')]) == 1
    assert 'too small' in capsys.readouterr().err
    assert not (tmp_path / 's.safetensors').exists()
    with pytest.raises(DataError, match='margin'):
        WarpFieldTrainer(DistillConfig(samples=64, margin_m=50.0), None, progress=False).run(
            [_textured(SIDE)], tmp_path / 'm.safetensors')


def test_a_colour_field_sees_colour_and_trains_from_a_colour_geotiff(tmp_path, lite0, capsys):
    gray_field = WarpField(WarpFieldConfig(color=False), lite0)
    colour_field = WarpField(WarpFieldConfig(color=True), lite0)
    g = _textured(SIDE)
    red = np.stack([g, np.zeros_like(g), np.zeros_like(g)], axis=2)
    green = np.stack([np.zeros_like(g), g, np.zeros_like(g)], axis=2)
    a, _ = colour_field.frozen(red)
    b, _ = colour_field.frozen(green)
    assert a.shape == (FROZEN_CHANNELS, SIDE // 8, SIDE // 8)
    assert (a - b).abs().mean() > 0.05 * a.abs().mean()             # the hue reaches the taps
    gray3 = np.repeat(g[..., None], 3, axis=2)
    assert torch.allclose(colour_field.frozen(gray3)[0], gray_field.frozen(g)[0], atol=1e-5)
    with pytest.raises(ShapeError, match='RGB'):
        colour_field.frozen(g)
    with pytest.raises(ShapeError, match='gray'):
        gray_field.frozen(red)

    path = tmp_path / 'rgb.tif'
    prof = {'driver': 'GTiff', 'width': 170, 'height': 170, 'count': 3, 'dtype': 'uint8',
            'crs': 'EPSG:32616', 'transform': from_origin(740000.0, 3740000.0, 0.5, 0.5)}
    t = _textured(170)
    with rasterio.open(path, 'w', **prof) as ds:
        ds.write(np.stack([t, 255 - t, t // 2]))
    (tmp_path / 'c.yaml').write_text('batch: 16\nfield:\n  hidden: 16\n  color: true\n')
    out = tmp_path / 'wf.safetensors'
    assert rewag(['warp-field', 'train', '--imagery', str(path), '--config',
                  str(tmp_path / 'c.yaml'), '--samples', '64', '--epochs', '1',
                  '--out', str(out)]) == 0
    field = load_field(out, lite0)
    assert field.cfg.color and 'color: true' in out.with_suffix('.yaml').read_text()
    import_pairs('cvusa', _cvusa(tmp_path / 'src', aerial=128), tmp_path / 'cv', 0.25)
    ev = tmp_path / 'ev'
    assert rewag(['eval-pairs', '--matcher', 'warp-field', '--weights', str(out), '--data',
                  str(tmp_path / 'cv'), '--headings', '0', '--out', str(ev)]) == 0
    assert json.loads((ev / 'metrics.json').read_text())['queries'] == 3


def test_row_affine_weights_each_ray_row_and_round_trips(tmp_path, lite0):
    cfg = WarpFieldConfig(row_affine=True)
    field = _probe_field(cfg)
    taps = _taps_with_square(0.0, 10.0)
    plain = _cols(field, taps, 0.0)
    assert torch.allclose(plain, _cols(_probe_field(WarpFieldConfig()), taps, 0.0))  # identity
    fwd = ray_geometry(cfg)[0][:, 0]
    with torch.no_grad():
        field.row_gain.zero_()
        field.row_gain[int(np.argmin(abs(fwd - 10.0)))] = 1.0    # only the row seeing 10 m ahead
    only = _cols(field, taps, 0.0)
    assert 0 < only.max() < plain.max()
    with torch.no_grad():
        field.row_gain.zero_()
        field.row_bias.fill_(2.0)
    big = torch.zeros(FROZEN_CHANNELS, 100, 100)                  # 400 m: every ray inside
    assert torch.allclose(_cols(field, big, 0.0, side=800), torch.full((cfg.columns,), 2.0))
    assert _cols(field, taps, 0.0).max() < 2.0                     # far rays leave 80 m
    field.backbone = lite0
    save_field(field, tmp_path / 'r.safetensors')
    back = load_field(tmp_path / 'r.safetensors', lite0)
    assert torch.equal(back.row_bias, field.row_bias) and back.cfg.row_affine


def test_context_convs_train_and_see_beyond_a_ray_point(tmp_path, lite0):
    cfg = WarpFieldConfig(hidden=16, context=1, color=False)
    field = WarpField(cfg, lite0)
    taps = torch.zeros(FROZEN_CHANNELS, 20, 20)
    taps[:, 10, 10] = 1.0
    enc = field.encode(taps)
    assert enc.shape == (16, 20, 20)
    assert not torch.equal(enc[:, 10, 11], field.encode(torch.zeros_like(taps))[:, 10, 11])
    assert torch.equal(enc[:, 2, 2], field.encode(torch.zeros_like(taps))[:, 2, 2])  # 3x3 only
    out = tmp_path / 'c.safetensors'
    before = field.context[0].weight.detach().clone()
    trainer = WarpFieldTrainer(DistillConfig(samples=64, epochs=1, batch=16, field=cfg), lite0,
                               progress=False)
    trainer.model.context.load_state_dict(field.context.state_dict())
    trainer.run([_textured(SIDE)], out)
    back = load_field(out, lite0)
    assert back.cfg.context == 1 and not torch.equal(back.context[0].weight, before)
    a = back.aerial_descriptors(_textured(SIDE), np.array([[0.0, 0.0, 0.0], [4.0, 2.0, 1.0]]))
    assert a.shape == (2, cfg.columns * cfg.dims) and np.isfinite(a).all()


def test_column_mix_lets_a_column_see_only_its_neighbours():
    cfg = WarpFieldConfig(column_mix=1, hidden=8)
    field = _probe_field(cfg)
    taps = _taps_with_square(0.0, 14.0, 2.0)
    alone = _cols(_probe_field(WarpFieldConfig(hidden=8)), taps, 0.0)
    lit = alone > 0
    assert lit[7:9].all() and not lit[:3].any() and not lit[-3:].any()
    change = (_cols(field, taps, 0.0) - _cols(field, torch.zeros_like(taps), 0.0)).abs()
    assert change[7:9].min() > 0
    near = torch.zeros(cfg.columns, dtype=torch.bool)
    for c in torch.nonzero(lit).flatten().tolist():
        near[max(0, c - 2):c + 3] = True                          # two kernel-3 convs: +- 2
    assert change[~near].max() == 0
    assert change[near & ~lit].max() > 0                           # it reaches the neighbours
    with torch.no_grad():
        field.column_mix[0][2].weight.zero_()
        field.column_mix[0][2].bias.zero_()
    assert torch.allclose(_cols(field, taps, 0.0), alone)          # a zero block is identity


def test_a_held_out_area_is_validated_on_and_never_trained_on(tmp_path, capsys):
    from safetensors.torch import load_file
    (tmp_path / 'd.yaml').write_text('batch: 16\nval_samples: 96\nval_pool: 4\n'
                                     'field:\n  hidden: 16\n')
    train = str(_geotiff(tmp_path / 'a.tif', 170))
    held = str(_geotiff(tmp_path / 'b.tif', 170, seed=5))
    cache = tmp_path / 'teacher.npz'
    base = ['warp-field', 'train', '--imagery', train, '--config', str(tmp_path / 'd.yaml'),
            '--samples', '64', '--epochs', '2', '--teacher-cache', str(cache)]
    assert rewag(base + ['--out', str(tmp_path / 'plain.safetensors')]) == 0
    assert 'held-out area' not in capsys.readouterr().out
    with_area = tmp_path / 'area.safetensors'
    assert rewag(base + ['--val-imagery', held, '--out', str(with_area)]) == 0
    assert 'held-out area R@1' in capsys.readouterr().out
    assert (tmp_path / 'teacher.val.npz').is_file()
    with np.load(tmp_path / 'teacher.val.npz') as z:
        assert len(z['recs']) == 96
    plain, area = load_file(tmp_path / 'plain.safetensors'), load_file(with_area)
    assert all(torch.equal(plain[k], area[k]) for k in plain)     # validation never trains
    log = json.loads(with_area.with_suffix('.log.json').read_text())
    for r in log:
        assert 0.0 <= r['area_r1'] <= 1.0 and -1.0 <= r['area_cosine'] <= 1.0
        assert 0 < r['area_poses'] <= 96
    stamp = (tmp_path / 'teacher.val.npz').stat().st_mtime_ns
    assert rewag(base + ['--val-imagery', held, '--out', str(with_area)]) == 0
    assert (tmp_path / 'teacher.val.npz').stat().st_mtime_ns == stamp     # reused


def test_dropout_acts_only_while_training(lite0):
    cfg = WarpFieldConfig(hidden=16, dropout=0.5)
    torch.manual_seed(0)
    noisy = WarpField(cfg, lite0)
    plain = WarpField(WarpFieldConfig(hidden=16), lite0)
    plain.load_state_dict(noisy.state_dict())
    taps = torch.rand(FROZEN_CHANNELS, SIDE // 8, SIDE // 8)
    pose = (torch.zeros(2), torch.tensor([0.0, 5.0]), torch.tensor([0.0, 1.0]))
    noisy.train()
    assert not torch.equal(noisy.columns(taps, SIDE, SIDE, *pose),
                           noisy.columns(taps, SIDE, SIDE, *pose))
    noisy.eval()
    assert torch.equal(noisy.columns(taps, SIDE, SIDE, *pose),
                       plain.eval().columns(taps, SIDE, SIDE, *pose))


def test_a_centred_projection_spends_no_dim_on_the_shared_direction():
    from rewag_ros.train.warp_field_trainer import fit_projection
    rng = np.random.default_rng(0)
    shared = np.zeros(112)
    shared[3] = 1.0
    spread = np.zeros(112)
    spread[7] = 1.0
    # every column = 10 x shared + a spread along axis 7 (unit variance) + small noise
    cols = (10 * shared + rng.normal(size=(4000, 1)) * spread
            + 0.01 * rng.normal(size=(4000, 112)))
    targets = cols.reshape(250, 16, 112).transpose(0, 2, 1).astype(np.float16)
    raw = fit_projection(targets, 1).numpy()[:, 0]
    centred = fit_projection(targets, 1, centred=True).numpy()[:, 0]
    assert abs(raw[3]) > 0.99                     # the mean direction takes the one dim
    assert abs(centred[7]) > 0.99 and abs(centred[3]) < 0.05


def test_a_field_teacher_with_an_identity_projection_is_the_view_warp_matcher(tmp_path, lite0):
    field = WarpField(WarpFieldConfig(color=True, dims=112, hidden=16), lite0)
    with torch.no_grad():
        field.projection.copy_(torch.eye(112))
    w = save_field(field, tmp_path / 'eye.safetensors')
    import_pairs('cvusa', _cvusa(tmp_path / 'src', aerial=128), tmp_path / 'cv', 0.25)
    runs = {}
    for matcher in ('view-warp', 'warp-field-teacher'):
        args = ['eval-pairs', '--matcher', matcher, '--data', str(tmp_path / 'cv'),
                '--headings', '0,90', '--out', str(tmp_path / matcher)]
        if matcher != 'view-warp':
            args += ['--weights', str(w)]
        assert rewag(args) == 0
        runs[matcher] = json.loads((tmp_path / matcher / 'metrics.json').read_text())
    a, b = runs['view-warp'], runs['warp-field-teacher']
    assert b['matcher'] == 'warp-field-teacher' and b['queries'] == a['queries'] == 6
    for k in ('r@1', 'r@5', 'median_rank', 'pose_acc', 'pose_acc_other_tile'):
        assert a[k] == b[k], k
    for k in ('mean_sim_positive', 'mean_sim_negative'):
        assert abs(a[k] - b[k]) < 1e-5, k
    with pytest.raises(SystemExit):
        rewag(['eval-pairs', '--matcher', 'warp-field-teacher', '--data', str(tmp_path / 'cv'),
               '--out', str(tmp_path / 'x')])


def test_a_wide_aerial_runs_through_the_backbone_in_tiles_with_the_same_taps(lite0):
    field = WarpField(WarpFieldConfig(hidden=16), lite0)
    img = np.repeat(_textured(512, seed=5)[..., None], 3, axis=2)
    with torch.no_grad():
        whole, n = field.frozen(img, tile_px=1024)
        tiled, m = field.frozen(img, tile_px=160)       # 4 x 4 tiles, the default halo
        short, _ = field.frozen(img, tile_px=160, halo_px=128)
    assert n == m == 512 and tiled.shape == whole.shape == (232, 64, 64)
    assert float((tiled - whole).abs().max()) <= 1e-5 * float(whole.abs().max())
    # the halo holds the taps' receptive field: a smaller one changes them
    assert float((short - whole).abs().max()) > 1e-3 * float(whole.abs().max())
    with pytest.raises(ShapeError, match='multiples of 16'):
        field.frozen(img, tile_px=100)


def test_the_backbone_runs_with_folded_batch_norms_and_optionally_in_bfloat16(lite0):
    """Folding changes only rounding; bfloat16 taps stay close to float32's, as float32."""
    from rewag_ros.model.backbone import fold_batch_norms
    folded = fold_batch_norms(lite0)
    assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in folded.modules())
    assert any(isinstance(m, torch.nn.BatchNorm2d) for m in lite0.modules())      # a copy
    x = torch.from_numpy(np.random.default_rng(0).normal(size=(2, 3, 64, 96)).astype(np.float32))
    with torch.no_grad():
        a, b = lite0.eval()(x), folded(x)
    assert not torch.equal(a, b) and float((a - b).abs().max()) <= 1e-5 * float(a.abs().max())
    with pytest.raises(ModelError, match='EfficientNetLite0'):
        fold_batch_norms(build_backbone('tiny'))
    field = WarpField(WarpFieldConfig(hidden=16), lite0)
    assert not any('fold' in k for k in field.state_dict())       # not saved with a field
    img = np.repeat(_textured(256, seed=3)[..., None], 3, axis=2)
    f32, b16 = field.taps(img), field.taps(img, torch.bfloat16)
    assert b16.dtype == torch.float32 and b16.shape == f32.shape == (232, 32, 32)
    cos = torch.nn.functional.cosine_similarity(f32.flatten(1).T, b16.flatten(1).T, dim=1)
    assert not torch.equal(f32, b16) and float(cos.min()) > 0.99
    with pytest.raises(ConfigError, match='valid: float32, bfloat16'):
        field.taps(img, torch.float16)
