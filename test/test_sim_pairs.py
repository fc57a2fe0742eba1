"""VIGOR-layout pairs: names, split lines, positive/semi-positive geometry, dataset info, CLI."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from rewag_ros.base.config import from_dict
from rewag_ros.io.vigor import (
    DatasetInfo,
    delta_px_to_offset_m,
    parse_pano_name,
    parse_satellite_name,
    read_split,
)
from rewag_ros.sim import materials as M
from rewag_ros.sim.config import PairsConfig
from rewag_ros.sim.pairs import tile_centres_for, write_pairs
from rewag_ros.sim.world import World

SMALL = {'count': 14, 'seed': 3, 'sat_px': 64, 'pano_width': 128, 'pano_height': 64,
         'test_fraction': 0.3, 'tile_size_m': 60.0}


@pytest.fixture(scope='module')
def world():
    return World.procedural(seed=2, size_km=0.4)


@pytest.fixture(scope='module')
def pairs(world, tmp_path_factory):
    out = tmp_path_factory.mktemp('pairs')
    write_pairs(world, from_dict(PairsConfig, SMALL), out)
    return out


def test_layout_and_names(pairs):
    city = 'Sim2'
    panos = sorted((pairs / city / 'panorama').iterdir())
    sats = sorted((pairs / city / 'satellite').iterdir())
    assert len(panos) == 14 and len(sats) >= 4
    for p in panos:
        parse_pano_name(p.name)
        img = cv2.imread(str(p))
        assert img.shape == (64, 128, 3)
    listed = (pairs / 'splits' / city / 'satellite_list.txt').read_text().split()
    assert sorted(listed) == sorted(s.name for s in sats)
    assert cv2.imread(str(sats[0])).shape == (64, 64, 3)
    info = DatasetInfo.read(pairs)
    assert info.mpp[city] == pytest.approx(60.0 / 64) and info.sat_px[city] == 64
    assert info.footprint_m(city) == pytest.approx(60.0)


def test_split_lines_are_geometrically_right(world, pairs):
    city = 'Sim2'
    split = pairs / 'splits' / city
    train = read_split(split / 'same_area_balanced_train.txt')
    test = read_split(split / 'same_area_balanced_test.txt')
    assert len(train) + len(test) == 14 and len(test) > 0 and len(train) > 0
    mpp = DatasetInfo.read(pairs).mpp[city]
    cams = []
    for label in train + test:
        _, lat, lon = parse_pano_name(label.pano)
        e, n, _ = world.ltp.to_enu(lat, lon)
        cams.append((float(e), float(n)))
        assert np.all(np.abs(label.deltas_px) <= 32 + 1e-6)          # inside all 4 tiles
        assert np.all(np.abs(label.deltas_px[0]) <= 16 + 1e-6)       # central quarter
        for sat, delta in zip(label.sats, label.deltas_px):
            slat, slon = parse_satellite_name(sat)
            se, sn, _ = world.ltp.to_enu(slat, slon)
            off = delta_px_to_offset_m(delta, mpp)[0]
            assert off == pytest.approx([e - se, n - sn], abs=0.02)
            assert (pairs / city / 'satellite' / sat).is_file()
    h, mat = world.surface(np.array(cams))             # cameras stand on free ground
    assert np.all(h < 0.2) and not np.any(mat == M.WATER)
    on_road = world.road_network().on_road(np.array(cams))
    assert on_road.mean() > 0.5                         # on_road_fraction 0.8


def test_tile_grid_positive_is_unique():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-100, 100, (500, 2))
    ij, centres = tile_centres_for(pts, (-200.0, -200.0, 200.0, 200.0), 60.0)
    assert ij.shape == (500, 4, 2)
    off = np.abs(pts[:, None] - centres)
    assert np.all(off[:, 0] <= 15 + 1e-9) and np.all(off <= 30 + 1e-9)
    assert all(len({tuple(t) for t in row}) == 4 for row in ij)


def test_pairs_are_deterministic(world, pairs, tmp_path):
    write_pairs(world, from_dict(PairsConfig, SMALL), tmp_path)
    a = (pairs / 'splits' / 'Sim2' / 'pano_label_balanced.txt').read_text()
    b = (tmp_path / 'splits' / 'Sim2' / 'pano_label_balanced.txt').read_text()
    assert a == b
    name = min((pairs / 'Sim2' / 'satellite').iterdir()).name
    assert (pairs / 'Sim2' / 'satellite' / name).read_bytes() == \
        (tmp_path / 'Sim2' / 'satellite' / name).read_bytes()


def test_cli_world_and_pairs(tmp_path):
    from rewag_ros.cli.main import main
    wdir = tmp_path / 'w'
    assert main(['sim', 'world', '--seed', '4', '--size-km', '0.3', '--out', str(wdir),
                 '--geotiff-mpp', '1.0']) == 0
    assert (wdir / 'world.yaml').is_file() and (wdir / 'satellite.tif').is_file()
    cfg = tmp_path / 'pairs.yaml'
    cfg.write_text('sat_px: 32\npano_width: 64\npano_height: 32\n')
    assert main(['sim', 'pairs', '--world', str(wdir), '--count', '3', '--seed', '1',
                 '--config', str(cfg), '--out', str(tmp_path / 'p')]) == 0
    assert len(list(Path(tmp_path / 'p' / 'Sim4' / 'panorama').iterdir())) == 3
    assert main(['sim', 'pairs', '--world', str(tmp_path / 'nope'), '--count', '3',
                 '--out', str(tmp_path / 'q')]) == 1


def test_region_restricts_positions(world):
    from rewag_ros.sim.pairs import sample_positions
    cfg = from_dict(PairsConfig, {'count': 30, 'region': [-100.0, -80.0, 40.0, 60.0]})
    pts = sample_positions(world, cfg, np.random.default_rng(0))
    assert pts.shape == (30, 2)
    assert np.all((pts >= (-100.0, -80.0)) & (pts <= (40.0, 60.0)))


def test_default_pairs_fit_the_shipped_model(tmp_path):
    """`rewag sim pairs` with its defaults -> `rewag eval-pairs` of the shipped weights runs."""
    import json

    from rewag_ros.base.paths import default_paths
    from rewag_ros.cli.main import main
    from rewag_ros.model.weights import read_weights
    weights = default_paths()['model']
    shipped = read_weights(weights)[0]
    d = PairsConfig()
    # satellite images are the model's footprint on a half-side stride: the DB tile is the
    # positive's central quarter; they are at least as sharp as the model's input
    assert d.tile_size_m == shipped.sat_footprint_m == 2 * shipped.tile_size_m
    assert d.tile_size_m / d.sat_px <= shipped.sat_footprint_m / shipped.sat_px
    wdir = tmp_path / 'w'
    World.procedural(seed=5, size_km=0.4).save(wdir)
    assert main(['sim', 'pairs', '--world', str(wdir), '--count', '6', '--seed', '1',
                 '--out', str(tmp_path / 'p')]) == 0
    assert main(['eval-pairs', '--weights', str(weights), '--data', str(tmp_path / 'p'),
                 '--split', 'pano_label_balanced.txt', '--out', str(tmp_path / 'e')]) == 0
    m = json.loads((tmp_path / 'e' / 'metrics.json').read_text())
    assert m['queries'] == 6 and m['gallery'] > 6
    # 60 m satellite images (half the footprint) are refused with the reason
    small = tmp_path / 'small.yaml'
    small.write_text('tile_size_m: 60.0\n')
    assert main(['sim', 'pairs', '--world', str(wdir), '--count', '3', '--config', str(small),
                 '--out', str(tmp_path / 'p60')]) == 0
    assert main(['eval-pairs', '--weights', str(weights), '--data', str(tmp_path / 'p60'),
                 '--split', 'pano_label_balanced.txt', '--out', str(tmp_path / 'e60')]) == 1
