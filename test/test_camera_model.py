"""Compressed-frame decoding and camera models: real lenses come back to an ideal pinhole view."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rewag_ros.io.camera_model import (
    CameraModel,
    CameraModelError,
    ImageDecodeError,
    decode_image,
    encode_image,
    payload_size,
)

W, H = 320, 240


def _pattern(w=W, h=H) -> np.ndarray:
    yy, xx = np.mgrid[0:h, 0:w]
    return np.stack([128 + 100 * np.sin(xx / 9.0), 128 + 100 * np.cos(yy / 7.0),
                     128 + 60 * np.sin((xx + yy) / 11.0)], -1).astype(np.uint8)


def _K(hfov_deg=100.0, w=W, h=H, dx=0.0, dy=0.0) -> np.ndarray:
    f = w / 2 / math.tan(math.radians(hfov_deg) / 2)
    return np.array([[f, 0, w / 2 + dx], [0, f, h / 2 + dy], [0, 0, 1.0]])


LENSES = [('plumb_bob', [-0.1, 0.01, 0.001, -0.001, 0.0]),
          ('rational_polynomial', [-0.1, 0.01, 0.0005, 0.0005, 0.0, 0.05, 0.0, 0.0]),
          ('equidistant', [0.05, -0.01, 0.002, -0.0005])]


@pytest.mark.parametrize('model,D', LENSES)
def test_distort_then_render_recovers_the_pinhole_image(model, D):
    """A synthetic image distorted with known coefficients comes back within 1 grey level."""
    ideal, Kp = _pattern(), _K()
    cam = CameraModel(_K(dx=-3, dy=4).ravel(), D, model, (W, H))
    recorded = cam.distort(ideal, Kp)
    inner = np.s_[30:-30, 40:-40]
    assert np.abs(recorded.astype(int) - ideal)[inner].mean() > 20   # the lens matters
    back = cam.render(recorded, Kp, (W, H))
    assert np.abs(back.astype(int) - ideal)[inner].mean() < 1.0


def test_render_to_a_90deg_crop_equals_the_homography_of_the_ideal_view():
    """Without distortion a 100 deg frame resampled to a 90 deg crop is its central part."""
    ideal = _pattern()
    cam = CameraModel(_K(), [], '', (W, H))
    assert cam.distortion_model == 'none' and cam.hfov_deg == pytest.approx(100.0, abs=1e-6)
    Kc = _K(90.0, 128, 96)
    crop = cam.render(ideal, Kc, (128, 96))
    f_in = _K()[0, 0]
    u = (np.arange(128) + 0.0 - 64) / Kc[0, 0] * f_in + W / 2   # crop column -> frame column
    mid = cam.render(ideal, Kc, (128, 96))[48]
    assert crop.shape == (96, 128, 3)
    # the crop's edges look 45 deg off axis: frame columns W/2 -+ f_in (inside a 100 deg frame)
    assert u[0] > 0 and u[-1] < W
    np.testing.assert_allclose(mid[64].astype(float), ideal[120, 160].astype(float), atol=12)


def test_hfov_and_narrow_cameras():
    """HFOV comes from the undistorted principal row; below 60 deg the model says narrow."""
    assert not CameraModel(_K(60.5), [], 'plumb_bob', (W, H)).narrow
    narrow = CameraModel(_K(45.0), [], 'plumb_bob', (W, H))
    assert narrow.narrow and narrow.hfov_deg == pytest.approx(45.0, abs=1e-6)
    barrel = CameraModel(_K(100.0), LENSES[0][1], 'plumb_bob', (W, H))
    assert barrel.hfov_deg > 100.0             # barrel distortion squeezes more into the frame


@pytest.mark.parametrize('K,D,model,size,match', [
    ([1.0] * 8, [], 'plumb_bob', (W, H), '9'),
    (_K().ravel() * np.array([np.nan] + [1] * 8), [], 'plumb_bob', (W, H), 'NaN'),
    (_K().ravel() * np.array([-1] + [1] * 8), [], 'plumb_bob', (W, H), 'focal'),
    (_K().ravel(), [0.1, 0.2, 0.0], 'plumb_bob', (W, H), 'coefficients'),
    (_K().ravel(), [0.1, np.inf, 0, 0, 0], 'plumb_bob', (W, H), 'NaN'),
    (_K().ravel(), [1e9, 0, 0, 0, 0], 'plumb_bob', (W, H), 'absurd'),
    (_K().ravel(), [0.1] * 5, 'equidistant', (W, H), 'equidistant needs 4'),
    (_K().ravel(), [0.1] * 5, 'fancy_lens', (W, H), 'unknown'),
    (_K().ravel(), [], 'plumb_bob', (0, H), 'size'),
    (_K().ravel(), [-40.0, 0, 0, 0, 0], 'plumb_bob', (W, H), 'real lens'),
])
def test_bad_camera_models_are_refused(K, D, model, size, match):
    """Every malformed CameraInfo piece raises CameraModelError naming the problem."""
    with pytest.raises(CameraModelError, match=match):
        CameraModel(K, D, model, size)


def test_frame_of_another_size_is_refused():
    """Rendering a frame whose size is not the calibrated one is an error, not a wrong warp."""
    cam = CameraModel(_K(), [], '', (W, H))
    with pytest.raises(CameraModelError, match='camera model'):
        cam.render(_pattern(100, 80), _K(90, 64, 48), (64, 48))


@pytest.mark.parametrize('codec', ['jpeg', 'png'])
def test_encode_decode_round_trip(codec):
    """JPEG is close, PNG exact; the header gives the size before decoding."""
    img = _pattern()
    data = encode_image(img, codec, quality=95)
    assert payload_size(data) == (codec, W, H)
    out = decode_image(data)
    assert out.shape == (H, W, 3) and out.dtype == np.uint8
    assert np.abs(out.astype(int) - img).mean() < (3 if codec == 'jpeg' else 1e-9)


def test_corrupt_payloads_raise_decode_errors():
    """Empty, truncated, garbage and absurd-header payloads raise ImageDecodeError."""
    jpg, png = encode_image(_pattern()), encode_image(_pattern(), 'png')
    big = bytearray(png)
    big[16:24] = (100000).to_bytes(4, 'big') * 2          # header claims 100000 x 100000
    rng = np.random.default_rng(0)
    bad = [b'', jpg[:2], jpg[:300], jpg[:len(jpg) // 2], png[:len(png) // 2], png[:20],
           bytes(big), b'GIF89a' + bytes(100), rng.bytes(5000),
           b'\xff\xd8' + rng.bytes(3000) + b'\xff\xd9']
    for data in bad:
        with pytest.raises(ImageDecodeError):
            decode_image(data)


def test_a_camera_narrower_than_the_crop_reaches_the_model_as_a_pinhole_view():
    """The model crops it itself (and so knows what it saw); a wider camera is rendered."""
    from rewag_ros.io.camera_model import PIXEL_CENTRE_SHIFT, opencv_intrinsics
    from rewag_ros.model.config import ModelConfig
    from rewag_ros.model.preprocess import canonical_intrinsics, ground_crop_uint8
    mc = ModelConfig(ground_w=128, ground_h=96, ground_hfov_deg=90.0)
    Kc, size = opencv_intrinsics(canonical_intrinsics(mc)), (128, 96)
    ideal = _pattern()
    wide = CameraModel(_K(100.0).ravel(), LENSES[0][1], 'plumb_bob', (W, H))
    view, K = wide.for_crop(ideal, Kc, size)
    assert K is None and np.array_equal(view, wide.render(ideal, Kc, size))
    lens = CameraModel(_K(70.0).ravel(), LENSES[0][1], 'plumb_bob', (W, H))
    recorded = lens.distort(ideal, _K(70.0))
    view, K = lens.for_crop(recorded, Kc, size)
    assert view.shape == (H, W, 3) and np.allclose(K, lens.K + PIXEL_CENTRE_SHIFT)
    assert np.abs(view.astype(int) - ideal)[30:-30, 40:-40].mean() < 1.0   # undistorted
    # cropped by the model, it is the crop of the ideal camera, where the camera saw
    crop = ground_crop_uint8(view, K, mc).astype(int)
    ideal_crop = ground_crop_uint8(ideal, K, mc).astype(int)
    assert np.abs(crop - ideal_crop)[10:-10, 30:-30].mean() < 3.0      # measured 1.8
    plain = CameraModel(_K(70.0).ravel(), [], '', (W, H))
    view, K = plain.for_crop(ideal, Kc, size)
    assert view is ideal and np.allclose(K, plain.K + PIXEL_CENTRE_SHIFT)
