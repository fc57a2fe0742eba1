"""``rewag eval-tour``: drives over a mosaic of pairs localize on the photos, not the geometry."""

import json
from itertools import pairwise

import cv2
import numpy as np
import pytest

from rewag_ros.base.config import replace
from rewag_ros.base.errors import ConfigError, DataError
from rewag_ros.cli.main import main as rewag
from rewag_ros.evaluation.pair_tour import (
    PairTourConfig,
    derangement,
    drive,
    localized_at,
    pair_mosaic,
    stop_bearings,
    summarize,
    tour_paths,
    write_mosaic_geotiff,
)
from rewag_ros.io.real_pairs import import_pairs
from rewag_ros.model.preprocess import canonical_intrinsics, panorama_crop
from rewag_ros.model.view_warp import ViewWarpConfig
from rewag_ros.sim.warped_pairs import aerial_pyramid, ground_panorama

MPP, SIDE = 0.5, 400             # 200 m aerials, the size of CVUSA's


def _texture(rng: np.random.Generator) -> np.ndarray:
    """Draw a colour aerial with edges at several scales: patches, "roofs", "trees"."""
    small = rng.uniform(0, 255, (6, 6, 3)).astype(np.float32)
    img = cv2.resize(small, (SIDE, SIDE), interpolation=cv2.INTER_CUBIC).clip(0, 255)
    img = img.astype(np.uint8)
    for _ in range(60):
        x, y = (int(v) for v in rng.integers(0, SIDE, 2))
        w, h = (int(v) for v in rng.integers(8, 80, 2))        # 4-40 m
        colour = tuple(int(v) for v in rng.integers(0, 256, 3))
        if rng.uniform() < 0.5:
            cv2.rectangle(img, (x, y), (x + w, y + h), colour, -1)
        else:
            cv2.circle(img, (x, y), w // 2, colour, -1)
    return img


def _pairs(tmp_path, n=9, seed=0):
    """CVUSA-format pairs whose photo is the aerial seen from its centre, imported."""
    rng = np.random.default_rng(seed)
    src = tmp_path / 'src'
    (src / 'ground').mkdir(parents=True)
    (src / 'aerial').mkdir()
    for i in range(n):
        aerial = _texture(rng)
        pano = ground_panorama(aerial_pyramid(aerial), MPP, SIDE * MPP / 2, -SIDE * MPP / 2,
                               2.5, 1232)                              # (616, 1232, 3)
        band = pano[176:400]          # CVUSA's 224 rows, its horizon 20 rows below their centre
        cv2.imwrite(str(src / 'ground' / f'{i:07d}.jpg'), band[..., ::-1])
        cv2.imwrite(str(src / 'aerial' / f'{i:07d}.jpg'), aerial[..., ::-1])
    return import_pairs('cvusa', src, tmp_path / 'pairs', MPP)


def test_mosaic_places_and_paths(tmp_path):
    data = _pairs(tmp_path, n=5)
    m = pair_mosaic(data, seed=3)
    assert m.image.shape == (3 * SIDE, 3 * SIDE, 3) and m.side_m == pytest.approx(600.0)
    assert sorted(m.grid[m.grid >= 0].tolist()) == list(range(5))
    for k in range(5):       # each place's aerial lies around its centre in the mosaic
        r, c = np.argwhere(m.grid == k)[0]
        assert m.centres[k] == pytest.approx(((c + 0.5) * 200 - 300, 300 - (r + 0.5) * 200))
    paths = tour_paths(m.grid, 4, 6, np.random.default_rng(0))
    for path in paths:
        cells = [tuple(np.argwhere(m.grid == k)[0]) for k in path]
        assert all(abs(a[0] - b[0]) + abs(a[1] - b[1]) == 1 for a, b in pairwise(cells))
    perm = derangement(5, np.random.default_rng(0))
    assert sorted(perm.tolist()) == list(range(5)) and not np.any(perm == np.arange(5))
    few = pair_mosaic(data, seed=3, places=3)
    assert few.image.shape == (2 * SIDE, 2 * SIDE, 3) and len(few.names) == 3
    assert set(few.names) < set(m.names) and (few.grid >= 0).sum() == 3
    # 'ahead': one photo along the leg just driven (the first stop: the next leg)
    west_east = [int(m.grid[0, 0]), int(m.grid[0, 1]), int(m.grid[1, 1])]   # east, then south
    ahead = PairTourConfig(look='ahead')
    got = [stop_bearings(m, west_east, i, ahead) for i in range(3)]
    assert got == [(90.0,), (90.0,), (180.0,)]
    assert stop_bearings(m, west_east, 1, PairTourConfig(headings=4)) == (0.0, 90.0, 180.0, 270.0)
    assert localized_at([500, 40, 20, 70, 10], 60) == 4
    assert localized_at([500, 40, 20], 60) == 1 and localized_at([10, 90], 60) is None


class _Recorder:
    """Stands in for the `Localizer` to record what a drive gives it (no filter here)."""

    def __init__(self):
        self.photos = []

    def add_odometry(self, t, x, y, yaw):
        return True

    def set_heading(self, t, yaw):
        pass

    def update(self, image, K, t):
        self.photos.append((image, K))
        return type('Estimate', (), {'mean': np.zeros(2), 'state': 'global_search'})()


def test_the_camera_and_the_imagery_can_be_a_users(tmp_path):
    import rasterio
    m = pair_mosaic(_pairs(tmp_path, n=4), seed=0)
    # coarser imagery: the same 400 m square at about 1.5 m per pixel, in the mosaic's frame
    with rasterio.open(write_mosaic_geotiff(m, tmp_path / 'coarse.tif', mpp=1.5)) as src:
        assert (src.width, src.height) == (267, 267)
        assert src.res[0] == pytest.approx(400 / 267)
        assert tuple(src.bounds) == pytest.approx((-200.0, -200.0, 200.0, 200.0))
    with rasterio.open(write_mosaic_geotiff(m, tmp_path / 'own.tif')) as src:
        assert src.res == pytest.approx((0.5, 0.5)) and src.width == 2 * SIDE
    # a 60° camera: each photo is the panorama cut at 60°, with that camera's intrinsics
    crop = ViewWarpConfig().crop_config()
    cfg = PairTourConfig(camera_hfov_deg=60.0, headings=2)
    rec = _Recorder()
    path = [int(m.grid[0, 0]), int(m.grid[0, 1])]
    drive(rec, m, path, np.arange(4), cfg, np.random.default_rng(0), crop)
    image, K = rec.photos[0]           # the first stop's photo to the north
    assert len(rec.photos) == 4 and image.shape == (crop.ground_h, crop.ground_w, 3)
    assert K[0, 0] == pytest.approx(crop.ground_w / 2 / np.tan(np.radians(30.0)))
    narrow = replace(crop, ground_hfov_deg=60.0)
    assert np.array_equal(image, panorama_crop(m.panoramas[path[0]], 0.0, narrow))
    assert not np.array_equal(image, panorama_crop(m.panoramas[path[0]], 0.0, crop))
    assert not np.allclose(K, canonical_intrinsics(crop))
    # a camera pitched down 10°: the same crop with its axis below the horizon
    rec = _Recorder()
    drive(rec, m, path, np.arange(4), replace(cfg, camera_pitch_deg=10.0),
          np.random.default_rng(0), crop)
    pitched = rec.photos[0][0]
    assert np.array_equal(pitched, panorama_crop(m.panoramas[path[0]], 0.0, narrow, 10.0))
    assert not np.array_equal(pitched, image)
    with pytest.raises(ConfigError, match='camera_hfov_deg'):
        PairTourConfig(camera_hfov_deg=40.0)


def test_the_summary_counts_what_the_filter_claimed_right_and_wrong():
    cfg = PairTourConfig(localized_m=60)
    errors = [[500, 40, 20], [300, 250, 200], [90, 30, 10]]
    states = [['global_search', 'tracking', 'tracking'],        # right from its first claim
              ['global_search', 'tracking', 'tracking'],        # a confident wrong pose
              ['tracking', 'global_search', 'global_search']]   # a wrong claim, then dropped
    s = summarize(errors, cfg, states)
    assert (s['localized'], s['wrong_lock_drives'], s['wrong_lock_stops']) == (2, 2, 3)
    assert (s['right_lock_stops'], s['tracking_at_end'], s['right_at_end']) == (2, 2, 1)
    assert s['states'] == states and 'states' not in summarize(errors, cfg)


def test_eval_tour_localizes_on_the_photos_and_not_on_the_control(tmp_path, capsys):
    # 25 places of 200 m (1 km square): room for many wrong offsets of an 8-stop drive
    data = _pairs(tmp_path, n=25)
    out = tmp_path / 'tour'
    assert rewag(['eval-tour', '--data', str(data), '--out', str(out), '--tours', '4',
                  '--stops', '8', '--seed', '0']) == 0
    r = json.loads((out / 'metrics.json').read_text())
    assert r['places'] == 25 and r['real']['drives'] == r['control']['drives'] == 4
    # the field finds the robot from its photos (3 of 4 measured); another place's photos
    # on the same paths leave it lost (0 of 4)
    assert r['real']['localized'] >= 2, r['real']['errors_m']
    assert r['control']['localized'] <= 1, r['control']['errors_m']
    final = {k: np.mean([e[-1] for e in r[k]['errors_m']]) for k in ('real', 'control')}
    assert final['real'] < final['control'], final
    # the lock state after every stop is kept; measured: no wrong lock in either run
    assert [len(st) for st in r['real']['states']] == [8] * 4
    assert r['control']['wrong_lock_drives'] <= 1, r['control']['states']
    assert (out / 'tour.png').stat().st_size > 10_000
    assert 'stops: 8' in (out / 'eval_tour_config.yaml').read_text()
    assert (out / 'map' / 'db' / 'field_map.safetensors').is_file()
    capsys.readouterr()
    assert rewag(['eval-tour', '--data', str(data), '--out', str(out)]) == 1
    assert 'exists; pick a new output folder' in capsys.readouterr().err


def test_pairs_that_are_not_at_the_aerial_centre_are_refused(tmp_path):
    data = _pairs(tmp_path, n=3)
    split = data / 'splits' / 'CVUSA' / 'same_area_balanced_test.txt'
    lines = split.read_text().splitlines()
    parts = lines[1].split()
    parts[2] = '12.0000'                 # the camera 3 m off its aerial's centre
    lines[1] = ' '.join(parts)
    split.write_text('\n'.join(lines) + '\n')
    with pytest.raises(DataError, match='not at the centre of its aerial'):
        pair_mosaic(data)
    with pytest.raises(Exception, match='stops'):
        PairTourConfig(stops=0)


def test_a_failed_run_leaves_no_output(tmp_path, capsys):
    import torch
    from safetensors.torch import save_file
    data = _pairs(tmp_path, n=3)
    bogus = tmp_path / 'not_a_model.safetensors'          # readable, but no model in it
    save_file({'x': torch.zeros(2)}, str(bogus))
    out = tmp_path / 'tour'
    assert rewag(['eval-tour', '--data', str(data), '--out', str(out),
                  '--weights', str(bogus)]) == 1
    assert 'error' in capsys.readouterr().err and not out.exists()
    assert rewag(['eval-tour', '--data', str(data), '--out', str(out),
                  '--weights', str(tmp_path / 'missing.safetensors')]) == 1
    assert 'does not exist' in capsys.readouterr().err and not out.exists()
