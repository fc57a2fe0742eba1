"""
The real-robot-style recording of a drive (``rewag sim drive --style robot``): lens and sensors.

A real robot's camera is wider than the network's 90 deg crop, distorted (OpenCV ``plumb_bob``:
k1, k2, p1, p2, k3), JPEG-compressed and mounted with a small yaw relative to ``base_link``.
`DistortingRenderer` renders such a frame exactly: it renders a wider *undistorted* pinhole
view with the World's ray marcher, then samples it at the undistorted position of every
distorted pixel (``cv2.undistortPoints`` iterated to convergence, checked by re-projecting with
``cv2.projectPoints``; the lens must be invertible over the whole image).

Pixel conventions: the distorted image's ``K`` uses OpenCV's (pixel centres at integer
coordinates, principal point ``((W - 1) / 2, (H - 1) / 2)`` plus ``principal_offset_px``); the
renderer's column ``u`` looks along normalised ``x = (u + 0.5 - W_r / 2) / f``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rewag_ros.base.config import check_ranges, param
from rewag_ros.base.errors import ConfigError, SimError
from rewag_ros.sim.sensors import GpsConfig, MagnetometerConfig

REPROJECTION_TOL_PX = 0.01


@dataclass(frozen=True)
class RobotStyleConfig:
    """Camera, compression and extra sensors of a robot-style bag (the topics: bag_writer)."""

    width: int = param(320, 'distorted image width (px)', (16, 8192))
    height: int = param(240, 'distorted image height (px)', (16, 8192))
    hfov_deg: float = param(100.0, 'undistorted horizontal FOV through the principal point '
                            '(deg)', (30.0, 150.0))
    distortion: tuple[float, float, float, float, float] = param(
        (-0.12, 0.02, 0.0005, -0.0003, 0.0), 'plumb_bob coefficients k1, k2, p1, p2, k3')
    principal_offset_px: tuple[float, float] = param(
        (1.5, -2.0), 'principal point (cx, cy) off the image centre (px)')
    camera_yaw_rad: float = param(0.05, "front_camera's yaw in base_link (left of forward > 0)",
                                  (-3.2, 3.2))
    camera_xyz_m: tuple[float, float] = param(
        (0.0, 0.0), "camera (x, y) in base_link (m; z is the camera's height_m); only (0, 0)")
    jpeg_quality: int = param(90, 'OpenCV JPEG quality', (1, 100))
    magnetometer: MagnetometerConfig = field(default_factory=MagnetometerConfig,
                                             metadata={'description': 'the field it measures'})
    gps: GpsConfig = field(default_factory=GpsConfig,
                           metadata={'description': 'the GPS receiver errors'})

    def __post_init__(self):
        """Reject sizes, FOVs and JPEG qualities that cannot describe a camera."""
        check_ranges(self)
        if self.camera_xyz_m != (0.0, 0.0):
            raise ConfigError('robot camera_xyz_m other than (0, 0) is not simulated (the '
                              'ground truth and the render share the base_link position)')


def distorted_intrinsics(cfg: RobotStyleConfig) -> np.ndarray:
    """``K (3, 3)`` whose undistorted horizontal FOV through the principal point is hfov_deg."""
    k1, k2, _, _, k3 = cfg.distortion
    x = np.tan(np.deg2rad(cfg.hfov_deg) / 2.0)
    r = np.linspace(0.0, x, 256)
    slope = 1.0 + 3 * k1 * r ** 2 + 5 * k2 * r ** 4 + 7 * k3 * r ** 6   # d r_d / d r
    if not np.all(slope > 0):
        raise ConfigError(f'robot distortion {list(cfg.distortion)} folds back before the '
                          f'{cfg.hfov_deg} deg image edge (not a real lens)')
    x_d = x * (1.0 + k1 * x ** 2 + k2 * x ** 4 + k3 * x ** 6)
    f = (cfg.width / 2.0) / x_d
    cx = (cfg.width - 1) / 2.0 + cfg.principal_offset_px[0]
    cy = (cfg.height - 1) / 2.0 + cfg.principal_offset_px[1]
    return np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])


def undistorted_rays(K: np.ndarray, D, size: tuple[int, int]) -> np.ndarray:
    """
    Normalised undistorted ``(x, y)`` of every pixel centre, ``(H, W, 2)``, for ``size=(W, H)``.

    Raises `SimError` when re-projecting them misses a pixel by more than 0.01 px (a lens that
    is not invertible over the image).
    """
    import cv2

    w, h = size
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pix = np.stack([u.ravel(), v.ravel()], -1)[:, None, :]
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    D = np.asarray(D, np.float64)
    xy = cv2.undistortPoints(pix, K, D, None, None, None, crit)
    pts = np.concatenate([xy.reshape(-1, 2), np.ones((xy.shape[0], 1))], 1)
    back, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), K, D)
    miss = float(np.max(np.abs(back.reshape(-1, 2) - pix[:, 0])))
    if not miss <= REPROJECTION_TOL_PX:
        raise SimError(f'distortion {D.tolist()} is not invertible over the {w}x{h} image '
                       f'(re-projection misses by {miss:.3g} px)')
    return xy.reshape(h, w, 2)


class DistortingRenderer:
    """
    ``render(x, y, yaw) -> (height, width, 3) uint8``: the distorted frame of a pinhole renderer.

    ``render_pinhole(x, y, yaw, camera) -> (H_r, W_r, 3)`` renders the undistorted view of a
    `CameraConfig`; `render_camera` is the wider camera it is called with (same focal length
    as the distorted image's centre, covering every distorted pixel).
    """

    def __init__(self, cfg: RobotStyleConfig, base_camera, render_pinhole):
        """Build the remap tables once; ``base_camera`` gives the non-geometry camera fields."""
        from rewag_ros.base.config import replace

        self.cfg = cfg
        self.K = distorted_intrinsics(cfg)
        self.D = np.asarray(cfg.distortion, float)
        rays = undistorted_rays(self.K, self.D, (cfg.width, cfg.height))
        f = float(self.K[0, 0])
        half_w = int(np.ceil(f * np.max(np.abs(rays[..., 0])) + 2.0))
        half_h = int(np.ceil(f * np.max(np.abs(rays[..., 1])) + 2.0))
        hfov = float(np.degrees(2.0 * np.arctan(half_w / f)))
        if hfov >= 179.0:
            raise SimError(f'the lens needs a {hfov:.0f} deg undistorted render; reduce hfov_deg')
        self.render_camera = replace(base_camera, model='pinhole', width=2 * half_w,
                                     height=2 * half_h, hfov_deg=hfov)
        self.map_x = (rays[..., 0] * f + half_w - 0.5).astype(np.float32)
        self.map_y = (rays[..., 1] * f + half_h - 0.5).astype(np.float32)
        self._render = render_pinhole

    def __call__(self, x: float, y: float, yaw: float) -> np.ndarray:
        """Distorted ``(height, width, 3)`` uint8 frame of the camera at (x, y) looking at yaw."""
        import cv2

        wide = self._render(x, y, yaw, self.render_camera)
        return cv2.remap(np.ascontiguousarray(wide), self.map_x, self.map_y,
                         interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
