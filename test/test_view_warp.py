"""The zero-shot view-warp matcher: warp geometry, ranking, refusals, ``eval-pairs`` on it."""

import json
import math

import cv2
import numpy as np
import pytest
import torch
from test_real_pairs import _cvusa  # the tiny CVUSA source folder

from rewag_ros.base.errors import ConfigError, GeometryError, ShapeError
from rewag_ros.cli.main import main as rewag
from rewag_ros.io.real_pairs import import_pairs
from rewag_ros.model.view_warp import ViewWarpConfig, ViewWarpMatcher, aerial_view

MPP = 0.1
SIDE = 400          # 40 m x 40 m aerial


@pytest.fixture(scope='module')
def matcher():
    torch.set_num_threads(1)
    return ViewWarpMatcher()


def _square_at(east_m, north_m, half_m=1.0):
    """Dark aerial with one white square centred (east_m, north_m) from the image centre."""
    img = np.full((SIDE, SIDE, 3), 40, np.uint8)
    c, r = SIDE / 2 + east_m / MPP, SIDE / 2 - north_m / MPP
    h = half_m / MPP
    img[int(r - h):int(r + h), int(c - h):int(c + h)] = 255
    return img


def _bright(view):
    rows, cols = np.nonzero(view[..., 0] > 200)
    return rows, cols


def test_square_north_is_ahead_at_heading_0_and_behind_at_180():
    cfg = ViewWarpConfig()
    aerial = _square_at(0.0, 10.0)
    rows, cols = _bright(aerial_view(aerial, MPP, cfg, heading_rad=0.0))
    assert len(rows) > 50
    # 10 m ahead of the camera: height * f / 10 px below the horizon, centred
    below = cfg.camera_height_m * cfg.focal_px / 10.0
    assert rows.mean() == pytest.approx(cfg.height_px / 2 + below, abs=3)
    assert cols.mean() == pytest.approx(cfg.width_px / 2, abs=3)
    assert len(_bright(aerial_view(aerial, MPP, cfg, heading_rad=math.pi))[0]) == 0
    top = aerial_view(aerial, MPP, cfg)[:cfg.height_px // 2]
    assert (top == cfg.fill_value).all()


def test_square_east_is_on_the_right_and_ahead_when_facing_east():
    cfg = ViewWarpConfig()
    rows, cols = _bright(aerial_view(_square_at(6.0, 10.0), MPP, cfg, heading_rad=0.0))
    assert len(cols) and cols.min() > cfg.width_px / 2
    rows, cols = _bright(aerial_view(_square_at(10.0, 0.0), MPP, cfg, heading_rad=math.pi / 2))
    assert cols.mean() == pytest.approx(cfg.width_px / 2, abs=3)
    # the camera offset moves the scene: standing 5 m east of the centre, it is 5 m ahead
    rows, _ = _bright(aerial_view(_square_at(10.0, 0.0), MPP, cfg, east_m=5.0,
                                  heading_rad=math.pi / 2))
    below = cfg.camera_height_m * cfg.focal_px / 5.0
    assert rows.mean() == pytest.approx(cfg.height_px / 2 + below, abs=4)


def _texture(rng):
    """Random smooth-ish texture: coarse noise upsampled, like blobs of fields and roads."""
    coarse = rng.integers(0, 255, (25, 25, 3), dtype=np.uint8)
    return cv2.resize(coarse, (SIDE, SIDE), interpolation=cv2.INTER_CUBIC)


def test_true_aerial_ranks_first(matcher):
    rng = np.random.default_rng(0)
    aerials = [_texture(rng) for _ in range(5)]
    heading = math.radians(70.0)
    ground = aerial_view(aerials[2], MPP, matcher.cfg, 1.0, -2.0, heading)
    g = matcher.descriptor(ground)
    assert g.shape == (112 * matcher.cfg.width_px // 16,)
    assert np.linalg.norm(g) == pytest.approx(1.0, abs=1e-5)
    sims = [matcher.similarity(ground, a, MPP, 1.0, -2.0, heading) for a in aerials]
    assert int(np.argmax(sims)) == 2
    assert sims[2] == pytest.approx(1.0, abs=1e-4)
    # the same aerial seen 180 deg away is a worse match than the true heading
    assert matcher.similarity(ground, aerials[2], MPP, 1.0, -2.0, heading + math.pi) < sims[2]


def test_bad_input_is_refused(matcher):
    square = np.zeros((64, 64, 3), np.uint8)
    with pytest.raises(ShapeError, match='square'):
        aerial_view(np.zeros((64, 80, 3), np.uint8), 0.2)
    with pytest.raises(ShapeError, match='uint8'):
        aerial_view(square.astype(np.float32), 0.2)
    for mpp in (0.0, -0.3, float('nan')):
        with pytest.raises(GeometryError, match='mpp'):
            aerial_view(square, mpp)
    with pytest.raises(GeometryError, match='heading_rad'):
        aerial_view(square, 0.2, heading_rad=float('inf'))
    with pytest.raises(ShapeError, match='crop_config'):
        matcher.descriptor(np.zeros((96, 128, 3), np.uint8))
    with pytest.raises(ConfigError, match='camera_height_m'):
        ViewWarpConfig(camera_height_m=0.0)
    with pytest.raises(ConfigError, match='multiple of 16'):
        ViewWarpConfig(width_px=250)
    with pytest.raises(ConfigError, match='no row'):
        ViewWarpConfig(band_top_frac=0.5, band_bottom_frac=0.5)


def test_eval_pairs_view_warp_end_to_end(tmp_path, capsys):
    import_pairs('cvusa', _cvusa(tmp_path / 'src', aerial=128), tmp_path / 'cv', 0.25)
    out = tmp_path / 'ev'
    assert rewag(['eval-pairs', '--matcher', 'view-warp', '--camera-height-m', '2.2',
                  '--data', str(tmp_path / 'cv'), '--headings', '0,180', '--out',
                  str(out)]) == 0
    m = json.loads((out / 'metrics.json').read_text())
    for key in ('r@1', 'r@5', 'r@1%', 'median_rank', 'pose_acc', 'pose_acc_other_tile',
                'mean_sim_positive', 'mean_sim_negative', 'view_warp_config', 'mpp', 'data'):
        assert key in m
    assert (m['queries'], m['gallery'], m['matcher']) == (6, 3, 'view-warp')
    assert m['view_warp_config']['camera_height_m'] == 2.2 and m['mpp'] == {'CVUSA': 0.25}
    assert 0.0 <= m['pose_acc'] <= 1.0
    assert (out / 'similarity_histogram.png').is_file() and (out / 'contact_sheet.png').is_file()
    assert 'view-warp (h=2.2 m, efficientnet_lite0): R@1' in capsys.readouterr().out
    # the paper's backbone in its place (HED's VGG-16 weights)
    assert rewag(['eval-pairs', '--matcher', 'view-warp', '--backbone', 'vgg16', '--data',
                  str(tmp_path / 'cv'), '--headings', '0', '--out', str(tmp_path / 'vgg')]) == 0
    v = json.loads((tmp_path / 'vgg' / 'metrics.json').read_text())
    assert v['view_warp_config']['backbone'] == 'vgg16' and v['queries'] == 3
    assert rewag(['eval-pairs', '--matcher', 'view-warp', '--backbone', 'resnet', '--data',
                  str(tmp_path / 'cv'), '--out', str(tmp_path / 'bad')]) == 1
    assert "unknown backbone 'resnet'" in capsys.readouterr().err


def test_eval_pairs_refuses_options_of_the_other_matcher(tmp_path, capsys):
    base = ['eval-pairs', '--data', str(tmp_path), '--out', str(tmp_path / 'o')]
    for extra, message in ((['--matcher', 'network'], '--weights is required'),
                           (['--matcher', 'view-warp', '--weights', 'm.safetensors'],
                            'uses no trained network'),
                           (['--weights', 'm.safetensors', '--camera-height-m', '2'],
                            'view-warp only'),
                           (['--weights', 'm.safetensors', '--backbone', 'vgg16'],
                            '--backbone applies to --matcher view-warp only'),
                           (['--weights', 'm.safetensors', '--aerial-precision', 'float32'],
                            '--aerial-precision applies to --matcher warp-field-table only')):
        with pytest.raises(SystemExit) as exc:
            rewag(base + extra)
        assert exc.value.code == 2 and message in capsys.readouterr().err
