"""Training pairs warped from aerial imagery: geometry, layout, loader, refusals, CLI."""

import math

import cv2
import numpy as np
import pytest

from rewag_ros.base.config import from_dict
from rewag_ros.base.errors import ConfigError, DataError
from rewag_ros.io.vigor import DatasetInfo, delta_px_to_offset_m, read_split
from rewag_ros.model.preprocess import panorama_crop
from rewag_ros.model.view_warp import ViewWarpConfig, aerial_view
from rewag_ros.sim.warped_pairs import (
    WarpedPairsConfig,
    aerial_pyramid,
    ground_panorama,
    write_warped_pairs,
)


def _aerial(side, seed=0):
    """Smooth random texture: every pose sees its own pattern."""
    rng = np.random.default_rng(seed)
    g = cv2.resize(rng.uniform(0, 255, (side // 16, side // 16, 3)).astype(np.float32),
                   (side, side), interpolation=cv2.INTER_CUBIC)
    return np.clip(g, 0, 255).astype(np.uint8)


def _corr(a, b):
    a, b = a.reshape(-1).astype(float), b.reshape(-1).astype(float)
    return float(np.corrcoef(a, b)[0, 1])


def test_a_panorama_crop_is_the_view_warp_of_the_aerial_at_that_pose():
    mpp, side = 0.25, 480
    img = _aerial(side)
    east, north = 52.0, -71.0                     # from the left / top edges
    pano = ground_panorama(aerial_pyramid(img), mpp, east, north, 2.5, 1024)
    assert pano.shape == (512, 1024, 3)
    assert (pano[:250] == 127).all()              # above the horizon: the fill
    cfg = ViewWarpConfig()
    # aerial_view puts the camera at the image centre + its offset (east, north)
    off_e, off_n = east - side * mpp / 2, north + side * mpp / 2
    for bearing in (0.0, 75.0, 200.0):
        crop = panorama_crop(pano, bearing, cfg.crop_config())
        want = aerial_view(img, mpp, cfg, off_e, off_n, math.radians(bearing))
        rows = slice(cfg.height_px // 2 + 8, cfg.height_px)      # the ground
        same = _corr(crop[rows], want[rows])
        turn = aerial_view(img, mpp, cfg, off_e, off_n, math.radians(bearing + 90.0))
        shift = aerial_view(img, mpp, cfg, off_e + 8.0, off_n, math.radians(bearing))
        turned, shifted = _corr(crop[rows], turn[rows]), _corr(crop[rows], shift[rows])
        assert same > 0.9, (bearing, same)
        assert same > turned + 0.3 and same > shifted + 0.2, (bearing, same, turned, shifted)


def test_the_pairs_are_labelled_with_the_tiles_that_hold_them(tmp_path):
    cfg = WarpedPairsConfig(aerial_mpp=0.5, tile_size_m=40.0, sat_px=64, pano_width=256,
                            panoramas_per_tile=2, orientations=2, grid_offsets=2, seed=3)
    out = write_warped_pairs([('a', _aerial(160)), ('b', _aerial(130, seed=1))], cfg,
                             tmp_path / 'wp')
    info = DatasetInfo.read(out)
    # 80 m -> 3 x 3 tiles of 40 m at a 20 m stride; 65 m -> 2 x 2 (the grid's slack is random)
    assert sorted(info.mpp) == ['W0d0o0', 'W0d0o1', 'W0d1o0', 'W0d1o1',
                                'W1d0o0', 'W1d0o1', 'W1d1o0', 'W1d1o1']
    assert all(info.footprint_m(c) == 40.0 for c in info.mpp)
    for city in ('W0d1o1', 'W1d0o0'):
        labels = read_split(out / 'splits' / city / 'pano_label_balanced.txt')
        tiles = (out / 'splits' / city / 'satellite_list.txt').read_text().split()
        assert len(labels) == 2 * len(tiles) and len(tiles) in (4, 9)
        for lb in labels:
            off = delta_px_to_offset_m(lb.deltas_px, info.mpp[city])
            assert np.abs(off[0]).max() <= 10.0 + 1e-6          # the positive: its own cell
            assert np.abs(off).max() <= 20.0 + 1e-6             # all four hold the camera
            assert set(lb.sats) <= set(tiles) and len(set(lb.sats)) == 4
            pano = cv2.imread(str(out / city / 'panorama' / lb.pano))
            assert pano.shape == (128, 256, 3)
        tile = cv2.imread(str(out / city / 'satellite' / tiles[0]))
        assert tile.shape == (64, 64, 3)
    n_train = len(read_split(out / 'splits' / 'W0d0o0' / 'same_area_balanced_train.txt'))
    n_test = len(read_split(out / 'splits' / 'W0d0o0' / 'same_area_balanced_test.txt'))
    assert n_train + n_test == 18
    saved = (out / 'rewag_dataset.yaml').read_text()
    assert 'warped_pairs_config' in saved and 'seed: 3' in saved
    again = write_warped_pairs([('a', _aerial(160)), ('b', _aerial(130, seed=1))], cfg,
                               tmp_path / 'wp2')
    assert (again / 'splits/W0d1o1/pano_label_balanced.txt').read_text() == \
        (out / 'splits/W0d1o1/pano_label_balanced.txt').read_text()


def test_the_trainer_reads_warped_pairs(tmp_path):
    from rewag_ros.model.config import ModelConfig
    from rewag_ros.train.dataset import VigorPairs
    cfg = WarpedPairsConfig(aerial_mpp=0.5, tile_size_m=40.0, sat_px=64, pano_width=256,
                            panoramas_per_tile=2, orientations=1, grid_offsets=1)
    out = write_warped_pairs([('a', _aerial(160))], cfg, tmp_path / 'wp')
    model = ModelConfig(tile_size_m=20.0, sat_footprint_m=40.0, sat_px=32, ground_w=64,
                        ground_h=48)
    pairs = VigorPairs([out], 'pano_label_balanced.txt', model, pano_width=256)
    batch = pairs.batch(np.arange(4), np.random.default_rng(0))
    assert batch.ground.shape[0] == 4


def test_bad_input_is_refused_and_leaves_nothing(tmp_path):
    cfg = WarpedPairsConfig(aerial_mpp=0.5, tile_size_m=40.0, sat_px=64, pano_width=256)
    with pytest.raises(DataError, match=r'2 x 2 tiles of 40.0 m .*small \(48 x 48 m\)'):
        write_warped_pairs([('small', _aerial(96))], cfg, tmp_path / 'wp')
    assert list(tmp_path.iterdir()) == []
    (tmp_path / 'taken').mkdir()
    with pytest.raises(DataError, match='exists'):
        write_warped_pairs([('a', _aerial(160))], cfg, tmp_path / 'taken')
    with pytest.raises(ConfigError, match='orientations must be one of'):
        WarpedPairsConfig(orientations=3)
    with pytest.raises(ConfigError, match='camera_height_m'):
        WarpedPairsConfig(camera_height_m=(2.5, 1.5))
    with pytest.raises(ConfigError):
        from_dict(WarpedPairsConfig, {'tile_size': 60.0})


def test_the_cli_warps_a_geotiff(tmp_path):
    import rasterio
    from rasterio.transform import from_origin

    from rewag_ros.cli.main import main as rewag
    path = tmp_path / 'rgb.tif'
    prof = {'driver': 'GTiff', 'width': 220, 'height': 220, 'count': 3, 'dtype': 'uint8',
            'crs': 'EPSG:32616', 'transform': from_origin(740000.0, 3740000.0, 0.5, 0.5)}
    with rasterio.open(path, 'w', **prof) as ds:
        ds.write(_aerial(220).transpose(2, 0, 1))
    (tmp_path / 'c.yaml').write_text('tile_size_m: 40.0\nsat_px: 64\npano_width: 256\n'
                                     'orientations: 1\ngrid_offsets: 1\n')
    out = tmp_path / 'wp'
    assert rewag(['pairs', 'warp', '--imagery', str(path), '--config', str(tmp_path / 'c.yaml'),
                  '--aerial-mpp', '0.5', '--panoramas-per-tile', '3', '--out', str(out)]) == 0
    labels = read_split(out / 'splits' / 'W0d0o0' / 'pano_label_balanced.txt')
    assert len(labels) == 3 * 16                  # 110 m -> 4 x 4 tiles of 40 m
    saved = (out / 'rewag_dataset.yaml').read_text()
    assert 'aerial_mpp: 0.5' in saved and 'panoramas_per_tile: 3' in saved
