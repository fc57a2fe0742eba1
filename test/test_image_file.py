"""RGB image files: channel order, JPEG quality, and failures that name the file."""

import cv2
import numpy as np
import pytest

from rewag_ros.base.errors import DataError, ShapeError, SimError
from rewag_ros.io.image_file import read_rgb, write_rgb


def _image(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = rng.integers(0, 256, (24, 40, 3), dtype=np.uint8)
    img[:4, :4] = (255, 0, 0)              # a pure red corner: a channel swap turns it blue
    return img


def test_png_round_trip_is_exact_and_rgb(tmp_path):
    img = _image()
    path = write_rgb(tmp_path / 'a.png', img)
    back = read_rgb(path)
    assert back.dtype == np.uint8 and back.shape == img.shape
    np.testing.assert_array_equal(back, img)
    assert tuple(back[0, 0]) == (255, 0, 0)
    assert tuple(cv2.imread(str(path))[0, 0]) == (0, 0, 255)      # on disk in OpenCV's BGR


def test_jpeg_quality_is_passed_to_the_encoder(tmp_path):
    img = _image(1)
    low = write_rgb(tmp_path / 'low.jpg', img, jpeg_quality=10)
    high = write_rgb(tmp_path / 'high.jpg', img, jpeg_quality=95)
    assert low.stat().st_size < 0.7 * high.stat().st_size
    err_low = np.abs(read_rgb(low).astype(int) - img).mean()
    err_high = np.abs(read_rgb(high).astype(int) - img).mean()
    assert err_high < err_low
    assert read_rgb(high)[1, 1, 0] > 150 > read_rgb(high)[1, 1, 2]     # still red, not blue


def test_failed_write_names_the_file_and_raises_the_callers_error(tmp_path):
    target = tmp_path / 'missing_dir' / 'tile.png'
    with pytest.raises(DataError, match=r'cannot write satellite tile .*missing_dir.*tile\.png'):
        write_rgb(target, _image(), 'satellite tile')
    with pytest.raises(SimError, match='cannot write panorama'):
        write_rgb(tmp_path / 'pano.notanimage', _image(), 'panorama', error=SimError)
    assert not any(tmp_path.iterdir())


def test_bad_arrays_are_refused_before_writing(tmp_path):
    with pytest.raises(ShapeError, match=r'\(H, W, 3\) uint8'):
        write_rgb(tmp_path / 'g.png', np.zeros((8, 8), np.uint8))
    with pytest.raises(ShapeError, match='float'):
        write_rgb(tmp_path / 'f.png', np.zeros((8, 8, 3), np.float32))
    assert not any(tmp_path.iterdir())


def test_unreadable_files_name_the_file(tmp_path):
    with pytest.raises(DataError, match=r'cannot read image .*nope\.png \(missing'):
        read_rgb(tmp_path / 'nope.png')
    bad = tmp_path / 'bad.jpg'
    bad.write_bytes(b'not a jpeg')
    with pytest.raises(DataError, match=r'cannot read panorama .*bad\.jpg'):
        read_rgb(bad, 'panorama')
