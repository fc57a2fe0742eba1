"""`rewag pairs import` (CVUSA, Dayton) and `rewag eval-pairs --headings` on the result."""

import json

import cv2
import numpy as np
import pytest

from rewag_ros.base.errors import DataError
from rewag_ros.cli.main import main as rewag
from rewag_ros.io.real_pairs import import_pairs, perspective_to_panorama
from rewag_ros.model import ModelConfig, build_model
from rewag_ros.model.preprocess import (
    canonical_intrinsics,
    ground_crop_uint8,
    panorama_crop,
)
from rewag_ros.model.weights import save_model
from rewag_ros.train.dataset import VigorPairs


def _cvusa(root, n=3, band=(56, 308), aerial=96, seed=0):
    rng = np.random.default_rng(seed)
    (root / 'ground').mkdir(parents=True)
    (root / 'aerial').mkdir()
    for i in range(n):
        cv2.imwrite(str(root / 'ground' / f'{i:07d}.jpg'),
                    rng.integers(0, 255, (*band, 3), dtype=np.uint8))
        cv2.imwrite(str(root / 'aerial' / f'{i:07d}.jpg'),
                    rng.integers(0, 255, (aerial, aerial, 3), dtype=np.uint8))
    return root


def _dayton(root, n=3, side=64, seed=0):
    """Write strips with a street panel of smooth gradients (so a crop can be compared)."""
    root.mkdir(parents=True)
    yy, xx = np.mgrid[0:side, 0:side]
    streets = []
    for i in range(n):
        street = np.stack([xx * 4 % 256, yy * 4 % 256, np.full_like(xx, 40 * i)], -1)
        street = street.astype(np.uint8)
        aerial = np.full((side, side, 3), 200, np.uint8)
        segs = np.zeros((side, 2 * side, 3), np.uint8)
        a2g = i % 2 == 1
        strip = np.concatenate([aerial, street, segs] if a2g else [street, aerial, segs], 1)
        name = f'pano{i}.x{10 * i}.y5.a-{30 + i}' + ('.a2g.png' if a2g else '.png')
        cv2.imwrite(str(root / name), cv2.cvtColor(strip, cv2.COLOR_RGB2BGR))
        streets.append(street)
    return root, streets


def test_cvusa_import_layout_and_padding(tmp_path):
    """Bands are padded to 2:1 panoramas; one tile per pair at zero offset; info written."""
    out = import_pairs('cvusa', _cvusa(tmp_path / 'src'), tmp_path / 'out', aerial_mpp=0.25)
    cfg = ModelConfig(sat_footprint_m=20.0, tile_size_m=10.0)
    data = VigorPairs(out, 'same_area_balanced_test.txt', cfg, pano_width=128, progress=False,
                      all_tiles=True)
    assert len(data) == 3 and len(data.sats) == 3
    assert data.panos.shape == (3, 64, 128, 3)
    np.testing.assert_array_equal(data.offsets_m, 0.0)
    assert (data.tile_ids == np.arange(3)[:, None]).all()
    assert np.isnan(data.given_bearing).all()
    pano = cv2.imread(str(next((out / 'CVUSA' / 'panorama').iterdir())))
    assert pano.shape == (154, 308, 3)
    assert not [p for p in tmp_path.iterdir() if p.name.startswith('.out.')]


def test_a_cvusa_band_is_padded_so_that_its_horizon_is_the_panoramas_centre_row(tmp_path):
    """The horizon of a CVUSA band lies 20 of 1,232 px below its centre; --horizon-deg 0: not."""
    from rewag_ros.io.real_pairs import CVUSA_HORIZON_DEG, pad_band_to_panorama
    band = np.zeros((224, 1232, 3), np.uint8)
    band[112 + 20] = 255                                  # the horizon row of a CVUSA band
    pano = pad_band_to_panorama(band, tmp_path / 'b.jpg', CVUSA_HORIZON_DEG)
    assert pano.shape == (616, 1232, 3) and np.flatnonzero(pano[:, 0, 0]).tolist() == [308]
    centred = pad_band_to_panorama(band, tmp_path / 'b.jpg', 0.0)
    assert np.flatnonzero(centred[:, 0, 0]).tolist() == [328]
    with pytest.raises(DataError, match='outside its 1232x616 panorama'):
        pad_band_to_panorama(band, tmp_path / 'b.jpg', 80.0)
    src = _cvusa(tmp_path / 'src', n=2, band=(224, 1232))
    for name in ('0000000.jpg', '0000001.jpg'):
        cv2.imwrite(str(src / 'ground' / name), band)
    for deg, row in ((None, 308), (0.0, 328)):          # the default: CVUSA's horizon
        out = tmp_path / f'out{deg}'
        args = [] if deg is None else ['--horizon-deg', str(deg)]
        assert rewag(['pairs', 'import', '--format', 'cvusa', str(src), '--out', str(out),
                      *args]) == 0
        pano = cv2.imread(str(next((out / 'CVUSA' / 'panorama').iterdir())))
        assert pano.shape == (616, 1232, 3)
        assert int(np.argmax(pano[:, 600, 0])) == row


@pytest.mark.parametrize('breakage, match', [
    ('missing', r'0000001\.jpg has no partner aerial image'),
    ('tall', r'0000000\.jpg: a CVUSA ground image must be a horizontal band'),
    ('garbage', r'cannot read image .*0000002\.jpg'),
])
def test_cvusa_bad_input_is_one_line_and_leaves_nothing(tmp_path, breakage, match):
    """A missing partner, a wrong aspect ratio or an unreadable file: named, nothing written."""
    src = _cvusa(tmp_path / 'src')
    if breakage == 'missing':
        (src / 'aerial' / '0000001.jpg').unlink()
    elif breakage == 'tall':
        cv2.imwrite(str(src / 'ground' / '0000000.jpg'), np.zeros((200, 308, 3), np.uint8))
    else:
        (src / 'ground' / '0000002.jpg').write_bytes(b'not a jpeg')
    with pytest.raises(DataError, match=match) as exc:
        import_pairs('cvusa', src, tmp_path / 'out')
    assert '\n' not in str(exc.value)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['src']
    assert rewag(['pairs', 'import', '--format', 'cvusa', str(src), '--out',
                  str(tmp_path / 'out')]) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ['src']


def test_import_refuses_existing_output(tmp_path):
    """An existing non-empty --out is never overwritten."""
    (tmp_path / 'out').mkdir()
    (tmp_path / 'out' / 'keep').write_text('x')
    with pytest.raises(DataError, match='already exists'):
        import_pairs('cvusa', _cvusa(tmp_path / 'src'), tmp_path / 'out')
    assert (tmp_path / 'out' / 'keep').read_text() == 'x'


def test_dayton_panel_order_and_view(tmp_path):
    """Both panel orders are read; the crop at bearing 0 reproduces the street panel."""
    src, streets = _dayton(tmp_path / 'src')
    out = import_pairs('dayton', src, tmp_path / 'out')
    cfg = ModelConfig(ground_w=64, ground_h=64, sat_footprint_m=30.0, tile_size_m=15.0)
    data = VigorPairs(out, 'same_area_balanced_test.txt', cfg, pano_width=256, progress=False)
    assert (data.given_bearing == 0.0).all()
    for i, street in enumerate(streets):
        crop = panorama_crop(data.panos[i], 0.0, cfg).astype(float)
        ref = ground_crop_uint8(street, None, cfg).astype(float)
        assert np.abs(crop - ref)[8:-8, 8:-8].mean() < 12.0, i
    assert (data.sats == 200).all()                     # the aerial panel, in both orders
    (src / 'bad.x1.y1.a3.png').write_bytes(cv2.imencode('.png', np.zeros((64, 200, 3)))[1])
    with pytest.raises(DataError, match=r'bad\.x1\.y1\.a3\.png: a Dayton strip must be 4 '):
        import_pairs('dayton', src, tmp_path / 'out2')


def test_perspective_projection_centre_column():
    """The view's centre ray lands on the panorama column of its bearing."""
    img = np.zeros((32, 32, 3), np.uint8)
    img[:, 15:17] = 255
    for bearing in (0.0, 90.0):
        pano = perspective_to_panorama(img, 90.0, bearing, pano_w=256)
        col = np.argmax(pano[64].sum(1))
        assert abs(col - ((bearing + 180) / 360 * 256 - 0.5)) <= 1.5
    assert canonical_intrinsics(ModelConfig()).shape == (3, 3)


def test_eval_pairs_headings_and_2to1_refusal(tmp_path):
    """--headings makes 4 queries per panorama (1 for perspective data); non-2:1 refused."""
    import_pairs('cvusa', _cvusa(tmp_path / 'src', aerial=128), tmp_path / 'cv', 0.25)
    src, _ = _dayton(tmp_path / 'dsrc')
    import_pairs('dayton', src, tmp_path / 'dy', aerial_mpp=2.0)
    cfg = ModelConfig(sat_footprint_m=30.0, tile_size_m=15.0)
    save_model(build_model(cfg), tmp_path / 'm.safetensors')
    for name, queries in (('cv', 12), ('dy', 3)):
        assert rewag(['eval-pairs', '--weights', str(tmp_path / 'm.safetensors'), '--data',
                      str(tmp_path / name), '--headings', '0,90,180,270', '--out',
                      str(tmp_path / f'ev_{name}')]) == 0
        m = json.loads((tmp_path / f'ev_{name}' / 'metrics.json').read_text())
        assert m['queries'] == queries and m['tiles'] == 3 and m['panoramas'] == 3
        assert {'r@1', 'r@5', 'pose_acc', 'pose_acc_other_tile', 'median_rank'} <= set(m)
        assert (tmp_path / f'ev_{name}' / 'similarity_histogram.png').is_file()
    pano = next((tmp_path / 'cv' / 'CVUSA' / 'panorama').iterdir())
    cv2.imwrite(str(pano), np.zeros((100, 308, 3), np.uint8))
    with pytest.raises(DataError, match=r'is 308x100, not 2:1'):
        VigorPairs(tmp_path / 'cv', 'same_area_balanced_test.txt', cfg, progress=False)
