"""
Domain randomization of training images (uint8 RGB in, uint8 RGB out; every draw seeded).

`RandomizationConfig` ranges, applied independently per image by `photometric`:
exposure gain, per-channel white balance, gamma, haze (blend towards a bright grey), Gaussian
blur, sensor noise and JPEG re-encoding (ground crops and satellite tiles alike).
`hfov_deg` is the camera HFOV range the canonical 90 deg crop is rendered with (then treated
as 90 deg: the network learns to tolerate a wrong FOV); `pitch_roll_deg` rotates/shifts the crop.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from rewag_ros.base.config import param
from rewag_ros.io.image_file import write_rgb


@dataclass(frozen=True)
class RandomizationConfig:
    """Ranges of the randomization (each drawn uniformly per image; 0-width = off)."""

    enabled: bool = param(True, 'apply the randomization at all')
    gain: tuple[float, float] = param((0.6, 1.5), 'exposure gain range')
    white_balance: float = param(0.15, 'per-channel gain spread (+-)', (0.0, 0.5))
    gamma: tuple[float, float] = param((0.7, 1.4), 'gamma range')
    haze: float = param(0.3, 'max blend towards grey (haze / washed-out colour)', (0.0, 1.0))
    blur_sigma: float = param(1.2, 'max Gaussian blur sigma (px)', (0.0, 5.0))
    noise: float = param(6.0, 'max sensor noise std (grey levels)', (0.0, 50.0))
    jpeg_quality: tuple[int, int] = param((30, 95), 'JPEG quality range')
    hfov_deg: tuple[float, float] = param((70.0, 100.0), 'ground camera HFOV range (deg)')
    pitch_roll_deg: float = param(5.0, 'max camera pitch and roll (deg)', (0.0, 20.0))


def photometric(img: np.ndarray, rng: np.random.Generator,
                cfg: RandomizationConfig) -> np.ndarray:
    """Randomize exposure, white balance, gamma, haze, blur, noise, JPEG of ``(H, W, 3)``."""
    if not cfg.enabled:
        return img
    x = img.astype(np.float32) / 255.0
    x = x * rng.uniform(*cfg.gain) * rng.uniform(1 - cfg.white_balance,
                                                 1 + cfg.white_balance, 3)
    x = np.clip(x, 0.0, 1.0) ** rng.uniform(*cfg.gamma)
    h = rng.uniform(0.0, cfg.haze)
    x = x * (1 - h) + h * rng.uniform(0.6, 0.9)
    s = rng.uniform(0.0, cfg.blur_sigma)
    if s > 0.3:
        x = cv2.GaussianBlur(x, (0, 0), s)
    x = x * 255.0 + rng.normal(0.0, rng.uniform(0.0, cfg.noise), x.shape)
    out = np.clip(x, 0, 255).astype(np.uint8)
    q = int(rng.integers(cfg.jpeg_quality[0], cfg.jpeg_quality[1] + 1))
    ok, buf = cv2.imencode('.jpg', out, [cv2.IMWRITE_JPEG_QUALITY, q])
    return cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if ok else out


def tilt(img: np.ndarray, hfov_deg: float, rng: np.random.Generator,
         cfg: RandomizationConfig) -> np.ndarray:
    """Approximate a camera pitch (vertical shift) and roll (rotation) of a pinhole crop."""
    if not cfg.enabled or cfg.pitch_roll_deg <= 0:
        return img
    h, w = img.shape[:2]
    f = w / 2.0 / math.tan(math.radians(hfov_deg) / 2.0)
    pitch, roll = rng.uniform(-cfg.pitch_roll_deg, cfg.pitch_roll_deg, 2)
    m = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), float(roll), 1.0)
    m[1, 2] += f * math.tan(math.radians(pitch))
    return cv2.warpAffine(img, m, (w, h), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REFLECT)


def sample_pairs(root, n: int, model_cfg, seed: int = 0) -> list[tuple[np.ndarray, ...]]:
    """First ``n`` test-split pairs of a VIGOR root: (90 deg crop, positive tile) uint8 RGB."""
    from rewag_ros.model.preprocess import panorama_crop
    from rewag_ros.train.dataset import VigorPairs
    d = VigorPairs(root, 'same_area_balanced_test.txt', model_cfg, max_pairs=n, progress=False)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(len(d)):
        b = rng.uniform(0.0, 360.0) if np.isnan(d.given_bearing[i]) else d.given_bearing[i]
        out.append((panorama_crop(d.panos[i], b, model_cfg), d.sats[d.tile_ids[i, 0]]))
    return out


def contact_sheet(sim: list[tuple[np.ndarray, np.ndarray]],
                  real: list[tuple[np.ndarray, np.ndarray]], path, cfg: RandomizationConfig,
                  seed: int = 0):
    """
    PNG: rows of (simulated crop, randomized crop, its tile, randomized tile) + real pairs.

    ``sim`` / ``real``: ``(ground crop (h, w, 3), tile (s, s, 3))`` uint8 RGB pairs at the
    model's input sizes (`sample_pairs`); the real ones are shown as they are, below.
    """
    from pathlib import Path
    rows = []
    for i, (g, t) in enumerate(sim):
        rng = np.random.default_rng([seed, i])
        hfov = float(rng.uniform(*cfg.hfov_deg))
        rg = photometric(tilt(g, hfov, rng, cfg), rng, cfg)
        rows.append([g, rg, t, photometric(t, rng, cfg)])
    for g, t in real:
        rows.append([g, g, t, t])
    h = max(g.shape[0] for g, _ in sim + real)

    def fit(img):
        return cv2.resize(img, (round(img.shape[1] * h / img.shape[0]), h))
    sheet = np.concatenate([np.concatenate([fit(x) for x in r], 1) for r in rows], 0)
    labels = ('sim', 'randomized', 'sim tile', 'randomized tile')
    x = 0
    for lab, img in zip(labels, rows[0]):
        cv2.putText(sheet, lab, (x + 3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1)
        x += fit(img).shape[1]
    cv2.putText(sheet, 'real (CVUSA / Dayton, as is)', (3, len(sim) * h + 12),
                cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_rgb(path, sheet, 'contact sheet')
