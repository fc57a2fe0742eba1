"""
Image preparation: the one place that maps camera / panorama / satellite pixels to net inputs.

The ground branch always sees the *canonical crop*: a rectilinear (pinhole) view with
``cfg.ground_hfov_deg`` horizontal FOV, square pixels, principal point at the image centre,
optical axis horizontal (horizon on the centre row), ``cfg.ground_w x cfg.ground_h`` pixels.

* `prepare_ground` maps a pinhole camera image with intrinsics K (from its CameraInfo) to the
  canonical crop with the homography ``K_net K^-1`` (same optical centre, no rotation; lens
  distortion is assumed already removed). With ``K=None`` the image is assumed to have the
  canonical FOV and a centred principal point and is only resized.
* `panorama_crop` renders the canonical crop looking along a compass bearing out of a
  north-aligned equirectangular panorama (VIGOR convention: north at the centre column, bearing
  increasing to the right, rows spanning +90 deg (top) .. -90 deg elevation).
* `prepare_satellite` resizes a north-up satellite tile (which must cover
  ``cfg.sat_footprint_m`` centred on the tile centre) to ``cfg.sat_px``.

All return ``(3, h, w)`` float32 tensors normalised with ``(rgb / 255 - mean) / std``.
"""

from __future__ import annotations

import functools
import math

import cv2
import numpy as np
import torch

from rewag_ros.base.errors import ShapeError
from rewag_ros.io.vigor import pano_column_of_bearing
from rewag_ros.model.config import ModelConfig


def _check_rgb(image: np.ndarray, what: str) -> np.ndarray:
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ShapeError(f'{what}: expected an (H, W, 3) uint8 RGB image, got shape '
                         f'{image.shape} dtype {image.dtype}')
    return image


def normalise(image: np.ndarray, cfg: ModelConfig) -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> (3, H, W) float32 normalised with ``cfg.mean`` / ``cfg.std``."""
    x = torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1).float().div_(255.0)
    mean = torch.tensor(cfg.mean).view(3, 1, 1)
    std = torch.tensor(cfg.std).view(3, 1, 1)
    return (x - mean) / std


def canonical_intrinsics(cfg: ModelConfig) -> np.ndarray:
    """K (3, 3) of the canonical ground crop."""
    f = cfg.ground_w / 2.0 / math.tan(math.radians(cfg.ground_hfov_deg) / 2.0)
    return np.array([[f, 0.0, cfg.ground_w / 2.0],
                     [0.0, f, cfg.ground_h / 2.0],
                     [0.0, 0.0, 1.0]])


def ground_crop_uint8(image: np.ndarray, K: np.ndarray | None, cfg: ModelConfig) -> np.ndarray:
    """Return the canonical crop as ``(ground_h, ground_w, 3)`` uint8 (see module docstring)."""
    image = _check_rgb(image, 'prepare_ground')
    h, w = image.shape[:2]
    if K is None:
        f = w / 2.0 / math.tan(math.radians(cfg.ground_hfov_deg) / 2.0)
        K = np.array([[f, 0.0, w / 2.0], [0.0, f, h / 2.0], [0.0, 0.0, 1.0]])
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ShapeError(f'prepare_ground: K must be (3, 3), got {K.shape}')
    # Pre-shrink large images with area averaging so the warp (scale f_net / f) does not alias.
    scale = 2.0 * canonical_intrinsics(cfg)[0, 0] / K[0, 0]
    if scale < 1.0:
        nw, nh = max(1, round(w * scale)), max(1, round(h * scale))
        image = cv2.resize(image, (nw, nh), interpolation=cv2.INTER_AREA)
        K = np.diag([nw / w, nh / h, 1.0]) @ K
    H = canonical_intrinsics(cfg) @ np.linalg.inv(K)
    return cv2.warpPerspective(image, H, (cfg.ground_w, cfg.ground_h), flags=cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)


def crop_coverage(image_wh: tuple[int, int], K: np.ndarray | None, cfg: ModelConfig,
                  columns: int) -> np.ndarray:
    """
    Which of ``columns`` equal vertical strips of the canonical crop the camera saw ``(C,)``.

    `ground_crop_uint8` fills the crop's pixels beyond a narrower camera's field of view with
    its border pixels, which carry no view; a strip counts as seen when its centre ray falls
    inside the camera's image (``image_wh``: its width and height; ``K=None``: the canonical
    crop itself, all seen).
    """
    if K is None:
        return np.ones(columns, dtype=bool)
    K = np.asarray(K, dtype=np.float64)
    Kn = canonical_intrinsics(cfg)
    u = (np.arange(columns) + 0.5) * cfg.ground_w / columns            # strip centres (px)
    x = K[0, 0] * (u - Kn[0, 2]) / Kn[0, 0] + K[0, 2]                  # on the horizon row
    return (x >= 0.0) & (x <= float(image_wh[0]))


def prepare_ground(image: np.ndarray, K: np.ndarray | None, cfg: ModelConfig) -> torch.Tensor:
    """Pinhole image ``(H, W, 3)`` uint8 RGB + intrinsics ``K (3, 3)`` -> ``(3, h, w)`` input."""
    return normalise(ground_crop_uint8(image, K, cfg), cfg)


@functools.lru_cache(maxsize=16)
def _north_maps(pano_hw: tuple[int, int], cfg: ModelConfig,
                pitch_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Panorama (column, row) of every canonical-crop pixel when looking north (pitched down)."""
    ph, pw = pano_hw
    Ki = np.linalg.inv(canonical_intrinsics(cfg))
    v, u = np.mgrid[0:cfg.ground_h, 0:cfg.ground_w].astype(np.float64) + 0.5
    rays = np.stack([u, v, np.ones_like(u)], -1) @ Ki.T            # x right, y down, z fwd
    if pitch_deg:                 # the camera's rays in the level frame: a turn about x
        c, s = math.cos(math.radians(pitch_deg)), math.sin(math.radians(pitch_deg))
        rays = rays @ np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]]).T
    bearing = np.degrees(np.arctan2(rays[..., 0], rays[..., 2]))   # clockwise from the axis
    elev = np.arctan2(-rays[..., 1], np.hypot(rays[..., 0], rays[..., 2]))
    col = pano_column_of_bearing(bearing, pw)
    row = (0.5 - elev / math.pi) * ph - 0.5
    return col, row.astype(np.float32)


def panorama_maps(pano_hw: tuple[int, int], bearing_deg: float, cfg: ModelConfig,
                  pitch_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """
    cv2.remap maps (map_x, map_y) of the canonical crop at ``bearing_deg`` in a panorama.

    Columns follow `rewag_ros.io.vigor.pano_column_of_bearing` (north at the centre column);
    a heading change is a circular column shift, so the maps for north are computed once.
    """
    col, row = _north_maps(tuple(pano_hw), cfg, float(pitch_deg))
    pw = pano_hw[1]
    map_x = np.mod(col + 0.5 + bearing_deg / 360.0 * pw, pw) - 0.5
    return map_x.astype(np.float32), row


def panorama_crop(pano: np.ndarray, bearing_deg: float, cfg: ModelConfig,
                  pitch_deg: float = 0.0) -> np.ndarray:
    """
    Canonical crop ``(ground_h, ground_w, 3)`` uint8 looking along compass ``bearing_deg``.

    ``pitch_deg``: the optical axis that far below the horizon (a camera pitched down; the
    crop is then no longer the canonical, level one).
    """
    pano = _check_rgb(pano, 'panorama_crop')
    mx, my = panorama_maps(pano.shape[:2], bearing_deg, cfg, pitch_deg)
    # Wrap around the 0/360 seam by padding one column on each side.
    padded = np.concatenate([pano[:, -1:], pano, pano[:, :1]], axis=1)
    return cv2.remap(padded, mx + 1.0, my, interpolation=cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REPLICATE)


def satellite_uint8(tile: np.ndarray, cfg: ModelConfig) -> np.ndarray:
    """North-up tile covering ``sat_footprint_m`` -> ``(sat_px, sat_px, 3)`` uint8."""
    tile = _check_rgb(tile, 'prepare_satellite')
    if tile.shape[0] != tile.shape[1]:
        raise ShapeError(f'prepare_satellite: tile must be square, got {tile.shape[:2]}')
    if tile.shape[0] == cfg.sat_px:
        return tile
    interp = cv2.INTER_AREA if tile.shape[0] > cfg.sat_px else cv2.INTER_LINEAR
    return cv2.resize(tile, (cfg.sat_px, cfg.sat_px), interpolation=interp)


def prepare_satellite(tile: np.ndarray, cfg: ModelConfig) -> torch.Tensor:
    """North-up satellite tile ``(H, H, 3)`` uint8 -> ``(3, sat_px, sat_px)`` input."""
    return normalise(satellite_uint8(tile, cfg), cfg)
