"""
Real camera input: decode compressed frames and undistort them to a pinhole view.

* `decode_image` turns a JPEG or PNG payload (``sensor_msgs/CompressedImage.data``) into an
  ``(H, W, 3)`` uint8 RGB array with OpenCV. The size is read from the header first (no
  decompression bomb), a JPEG must end with its end-of-image marker (a truncated frame would
  otherwise decode with a grey bottom) and anything OpenCV cannot decode raises
  `ImageDecodeError`. Flipped bits inside the entropy-coded data can still decode to a garbled
  picture: that is not detectable from the payload.
* `CameraModel` holds a camera's intrinsics ``K (3, 3)``, distortion coefficients ``D (n,)``
  and distortion model as ``sensor_msgs/CameraInfo`` gives them: ``plumb_bob`` (OpenCV's
  k1 k2 p1 p2 k3), ``rational_polynomial`` (k1 k2 p1 p2 k3 k4 k5 k6, OpenCV's 8-coefficient
  model), ``equidistant`` (k1..k4, OpenCV's ``fisheye``) or none (empty D). `CameraModel.render`
  resamples a frame to any ideal pinhole view ``K_out`` (e.g. the network's canonical 90 deg
  crop) with one ``cv2.remap`` through ``initUndistortRectifyMap``; the maps are cached. Large
  frames are first shrunk with area averaging so the resampling does not alias.

Field of view: a camera whose horizontal FOV (`CameraModel.hfov_deg`, measured on the
undistorted principal row) is at least `MIN_HFOV_DEG` (60 deg) is resampled to the crop as is;
the parts of a 90 deg crop that a narrower camera does not see are filled by repeating its edge
pixels. Below 60 deg most of the crop would be such padding: `CameraModel.narrow` is true and
the caller warns (the frame is still used).
"""

from __future__ import annotations

import math
import struct

import cv2
import numpy as np

from rewag_ros.base.errors import RewagError

DISTORTION_COEFFS: dict[str, tuple[int, ...]] = {
    'plumb_bob': (4, 5),
    'rational_polynomial': (8, 12, 14),
    'equidistant': (4,),
    'none': (0,),
}
MIN_HFOV_DEG = 60.0
NARROWER_DEG = 0.5         # `for_crop`: a camera narrower than the crop by more than this
MAX_SIDE_PX = 8192
MAX_PIXELS = 40_000_000
MAX_COEFF = 1e3            # |D_i| beyond this is not a real lens
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
_ITER = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-10)
# The network's crop pixel u looks along (u + 0.5 - w / 2) / f (how it was trained, see
# model.preprocess); OpenCV's maps (`CameraModel.render`) put pixel centres at integers, so the
# same rays need the principal point half a pixel lower.
PIXEL_CENTRE_SHIFT = np.array([[0.0, 0.0, 0.5], [0.0, 0.0, 0.5], [0.0, 0.0, 0.0]])


def opencv_intrinsics(K_crop: np.ndarray) -> np.ndarray:
    """``K (3, 3)`` of the network's crop -> the same rays in OpenCV's pixel convention."""
    return np.asarray(K_crop, dtype=np.float64) - PIXEL_CENTRE_SHIFT


class ImageDecodeError(RewagError, ValueError):
    """A compressed image payload is empty, truncated, corrupt or not JPEG/PNG."""


class CameraModelError(RewagError, ValueError):
    """
    Camera intrinsics or distortion coefficients are unusable (NaN, wrong count, absurd).

    ``what`` says which part: ``'camera_info'`` (K or size) or ``'distortion'`` (D, model).
    """

    def __init__(self, message: str, what: str = 'camera_info'):
        super().__init__(message)
        self.what = what


# --------------------------------------------------------------------------- decoding

def _jpeg_size(data: bytes) -> tuple[int, int]:
    """(width, height) from the first SOF segment of a JPEG stream."""
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise ImageDecodeError(f'JPEG: no marker at byte {i} (corrupt header)')
        marker = data[i + 1]
        if marker == 0xFF:            # fill byte
            i += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        if marker in (0xD9, 0xDA):
            break
        (length,) = struct.unpack('>H', data[i + 2:i + 4])
        if marker in _JPEG_SOF:
            if i + 9 > n:
                break
            h, w = struct.unpack('>HH', data[i + 5:i + 9])
            return w, h
        i += 2 + length
    raise ImageDecodeError('JPEG: no frame header (SOF) before the image data; truncated or '
                           'corrupt payload')


def payload_size(data: bytes) -> tuple[str, int, int]:
    """Return ``(codec, width, height)`` of a JPEG/PNG payload from its header alone."""
    if data[:2] == b'\xff\xd8':
        return ('jpeg',) + _jpeg_size(data)
    if data[:8] == _PNG_MAGIC:
        if len(data) < 24 or data[12:16] != b'IHDR':
            raise ImageDecodeError('PNG: missing IHDR header (truncated or corrupt payload)')
        w, h = struct.unpack('>II', data[16:24])
        return 'png', w, h
    raise ImageDecodeError(f'payload is neither JPEG nor PNG (first bytes {data[:8].hex()})')


def decode_image(data) -> np.ndarray:
    """JPEG/PNG bytes -> ``(H, W, 3)`` uint8 RGB (grey and RGBA become RGB); see module doc."""
    data = bytes(data)
    if not data:
        raise ImageDecodeError('empty compressed image payload')
    codec, w, h = payload_size(data)
    if w <= 0 or h <= 0 or w > MAX_SIDE_PX or h > MAX_SIDE_PX or w * h > MAX_PIXELS:
        raise ImageDecodeError(f'{codec} header says {w}x{h} px: empty or absurd (max '
                               f'{MAX_SIDE_PX} px a side, {MAX_PIXELS} px)')
    if codec == 'jpeg' and not data.rstrip(b'\x00').endswith(b'\xff\xd9'):
        raise ImageDecodeError('JPEG payload does not end with the end-of-image marker '
                               '(truncated frame)')
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.ndim != 3 or bgr.shape[:2] != (h, w):
        raise ImageDecodeError(f'OpenCV could not decode the {w}x{h} {codec} payload '
                               f'({len(data)} bytes): corrupt or truncated')
    return np.ascontiguousarray(bgr[:, :, ::-1])


def encode_image(rgb: np.ndarray, codec: str = 'jpeg', quality: int = 90) -> bytes:
    """``(H, W, 3)`` uint8 RGB -> JPEG or PNG bytes (what a camera driver publishes)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise CameraModelError(f'image must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}')
    ext, params = (('.jpg', [cv2.IMWRITE_JPEG_QUALITY, int(quality)]) if codec == 'jpeg'
                   else ('.png', []))
    ok, buf = cv2.imencode(ext, np.ascontiguousarray(rgb[:, :, ::-1]), params)
    if not ok:
        raise ImageDecodeError(f'OpenCV could not encode a {rgb.shape} image as {codec}')
    return buf.tobytes()


# --------------------------------------------------------------------------- camera model

def _check_K(K) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.size != 9:
        raise CameraModelError(f'K has {K.size} entries, expected 9 (row-major 3x3)')
    K = K.reshape(3, 3)
    if not np.all(np.isfinite(K)):
        raise CameraModelError('K contains NaN/inf')
    if K[2, 2] == 0 or K[0, 0] / K[2, 2] <= 0 or K[1, 1] / K[2, 2] <= 0:
        raise CameraModelError(f'K has non-positive focal lengths: {K.tolist()}')
    K = K / K[2, 2]
    if np.any(K[2, :2] != 0) or K[1, 0] != 0:
        raise CameraModelError(f'K is not an upper-triangular camera matrix: {K.tolist()}')
    return K


def _check_D(D, model: str) -> tuple[np.ndarray, str]:
    D = np.asarray(D, dtype=np.float64).reshape(-1)
    model = (model or '').strip().lower()
    if not model or model == 'none':
        model = 'plumb_bob' if D.size else 'none'
    if model not in DISTORTION_COEFFS:
        raise CameraModelError(f'distortion model {model!r} unknown; supported: '
                               f'{sorted(DISTORTION_COEFFS)}', 'distortion')
    if not np.all(np.isfinite(D)):
        raise CameraModelError(f'distortion coefficients contain NaN/inf: {D.tolist()}',
                               'distortion')
    if D.size and np.abs(D).max() > MAX_COEFF:
        raise CameraModelError(f'distortion coefficient of magnitude {np.abs(D).max():.3g} is '
                               f'absurd (> {MAX_COEFF:g})', 'distortion')
    if not np.any(D):
        return np.zeros(0), 'none'
    counts = DISTORTION_COEFFS[model]
    if D.size not in counts:
        raise CameraModelError(f'{model} needs {" or ".join(map(str, counts))} coefficients, '
                               f'got {D.size}', 'distortion')
    return D, model


class CameraModel:
    """
    A calibrated camera: ``K (3, 3)``, ``D (n,)``, distortion model, ``size = (width, height)``.

    Validated on construction (`CameraModelError`); `render` resamples frames of this camera to
    an ideal pinhole view.
    """

    def __init__(self, K, D, distortion_model: str, size: tuple[int, int]):
        w, h = (int(v) for v in size)
        if w <= 0 or h <= 0 or w > MAX_SIDE_PX or h > MAX_SIDE_PX:
            raise CameraModelError(f'camera size {w}x{h} is empty or absurd')
        self.K = _check_K(K)
        self.D, self.distortion_model = _check_D(D, distortion_model)
        self.size = (w, h)
        self.hfov_deg = self._hfov_deg()
        self._maps: dict[tuple, tuple[float, np.ndarray, np.ndarray]] = {}

    @property
    def narrow(self) -> bool:
        """Whether the horizontal FOV is below `MIN_HFOV_DEG` (the crop is mostly padding)."""
        return self.hfov_deg < MIN_HFOV_DEG

    def __eq__(self, other) -> bool:
        """Return whether both have the same intrinsics, coefficients, model and size."""
        return (isinstance(other, CameraModel) and self.size == other.size
                and self.distortion_model == other.distortion_model
                and np.array_equal(self.K, other.K) and np.array_equal(self.D, other.D))

    def __hash__(self):
        """Hash of the size and model (the arrays are compared by `__eq__`)."""
        return hash((self.size, self.distortion_model))

    def undistort_points(self, uv: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(N, 2)`` -> normalised undistorted image coordinates ``(N, 2)``."""
        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        if self.distortion_model == 'none':
            out = cv2.undistortPoints(pts, self.K, None)
        elif self.distortion_model == 'equidistant':
            out = cv2.fisheye.undistortPoints(pts, self.K, self.D.reshape(4, 1),
                                              criteria=_ITER)
        else:
            out = cv2.undistortPoints(pts, self.K, self.D, criteria=_ITER)
        return out.reshape(-1, 2)

    def project(self, xn: np.ndarray) -> np.ndarray:
        """Normalised undistorted coordinates ``(N, 2)`` -> pixel coordinates ``(N, 2)``."""
        pts = np.concatenate([np.asarray(xn, np.float64).reshape(-1, 2),
                              np.ones((len(xn), 1))], 1).reshape(-1, 1, 3)
        zero = np.zeros(3)
        if self.distortion_model == 'equidistant':
            uv, _ = cv2.fisheye.projectPoints(pts, zero, zero, self.K, self.D.reshape(4, 1))
        else:
            uv, _ = cv2.projectPoints(pts, zero, zero, self.K, self.D if self.D.size else None)
        return uv.reshape(-1, 2)

    def _hfov_deg(self) -> float:
        """Return the HFOV on the principal row; refuse coefficients that fold the axes."""
        w, h = self.size
        cx, cy = self.K[0, 2], self.K[1, 2]
        edge = np.array([[0.0, cy], [float(w), cy], [cx, 0.0], [cx, float(h)]])
        xn = self.undistort_points(edge)
        with np.errstate(all='ignore'):
            err = np.abs(self.project(xn) - edge).max() if np.all(np.isfinite(xn)) else np.inf
        if not err < 0.5 or not xn[1, 0] > xn[0, 0]:
            raise CameraModelError('the distortion coefficients do not invert over the image '
                                   f'(round trip error {err:.3g} px at its edges): not a real '
                                   'lens, or a calibration for another image size', 'distortion')
        return math.degrees(math.atan(xn[1, 0]) - math.atan(xn[0, 0]))

    def maps(self, K_out: np.ndarray, size_out: tuple[int, int]
             ) -> tuple[float, np.ndarray, np.ndarray]:
        """
        Return ``(shrink, map_x, map_y)`` of the view ``K_out``, ``size_out = (w, h)``.

        ``map_x/map_y (h, w)`` float32 index the frame after shrinking it by ``shrink`` (<= 1).
        """
        K_out = np.asarray(K_out, dtype=np.float64)
        key = (K_out.tobytes(), tuple(int(v) for v in size_out))
        if key in self._maps:
            return self._maps[key]
        shrink = min(1.0, 2.0 * K_out[0, 0] / self.K[0, 0])
        w, h = self.size
        sw, sh = max(1, round(w * shrink)), max(1, round(h * shrink))
        K = np.diag([sw / w, sh / h, 1.0]) @ self.K
        I3 = np.eye(3)
        if self.distortion_model == 'equidistant':
            mx, my = cv2.fisheye.initUndistortRectifyMap(K, self.D.reshape(4, 1), I3, K_out,
                                                         key[1], cv2.CV_32FC1)
        else:
            D = self.D if self.D.size else None
            mx, my = cv2.initUndistortRectifyMap(K, D, I3, K_out, key[1], cv2.CV_32FC1)
        if len(self._maps) > 8:
            self._maps.clear()
        self._maps[key] = (sw / w, mx, my)
        return self._maps[key]

    def render(self, rgb: np.ndarray, K_out: np.ndarray, size_out: tuple[int, int]
               ) -> np.ndarray:
        """Frame ``(H, W, 3)`` uint8 of this camera -> pinhole view ``(h, w, 3)`` uint8."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise CameraModelError(f'frame must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}')
        if (rgb.shape[1], rgb.shape[0]) != self.size:
            raise CameraModelError(f'frame is {rgb.shape[1]}x{rgb.shape[0]}, the camera model '
                                   f'{self.size[0]}x{self.size[1]}')
        shrink, mx, my = self.maps(K_out, size_out)
        if shrink < 1.0:
            sw, sh = (max(1, round(v * shrink)) for v in self.size)
            rgb = cv2.resize(rgb, (sw, sh), interpolation=cv2.INTER_AREA)
        return cv2.remap(rgb, mx, my, interpolation=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)

    def pinhole(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """
        Frame ``(H, W, 3)`` uint8 -> ``(image, K)``: the same camera as an ideal pinhole.

        Undistorted at its own intrinsics and size (as is without distortion); ``K (3, 3)`` in
        the network's pixel convention (`PIXEL_CENTRE_SHIFT`).
        """
        K = self.K + PIXEL_CENTRE_SHIFT
        if not np.any(self.D):
            return np.asarray(rgb), K
        return self.render(rgb, self.K, self.size), K

    def for_crop(self, rgb: np.ndarray, K_out: np.ndarray, size_out: tuple[int, int]
                 ) -> tuple[np.ndarray, np.ndarray | None]:
        """
        Frame -> ``(image, K)`` for the model's crop ``K_out`` (OpenCV's convention), ``size_out``.

        ``(render(...), None)``: the frame resampled into the crop; a camera narrower than the
        crop gives its `pinhole` view instead, with its ``K``, which the model crops itself and
        so knows which part of its view the camera saw (a warp field leaves the rest out).
        """
        crop_hfov = math.degrees(2 * math.atan(size_out[0] / 2 / K_out[0][0]))
        if self.hfov_deg < crop_hfov - NARROWER_DEG:    # not a 90° camera's rounding
            return self.pinhole(rgb)
        return self.render(rgb, K_out, size_out), None

    def distort(self, pinhole: np.ndarray, K_in: np.ndarray) -> np.ndarray:
        """
        Invert `render` (for tests and the simulator): pinhole view -> this camera's frame.

        ``pinhole (h, w, 3)`` uint8 with intrinsics ``K_in`` -> the ``(H, W, 3)`` frame.
        """
        w, h = self.size
        v, u = np.mgrid[0:h, 0:w].astype(np.float64)
        rays = self.undistort_points(np.stack([u.ravel(), v.ravel()], -1))
        mx = (K_in[0, 0] * rays[:, 0] + K_in[0, 2]).reshape(h, w).astype(np.float32)
        my = (K_in[1, 1] * rays[:, 1] + K_in[1, 2]).reshape(h, w).astype(np.float32)
        return cv2.remap(np.asarray(pinhole), mx, my, interpolation=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_CONSTANT)
