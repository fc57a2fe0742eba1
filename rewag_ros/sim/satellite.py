"""
Orthographic north-up satellite renderer (sun shadows, season, colour response) + GeoTIFF.

Shadows are found by a log-step sweep of the height field toward the sun:
``S_{k+1}(p) = max(S_k(p), S_k(p + 2^k v) - 2^k * rise)``, so a shadow of length L costs
``log2(L)`` shifted maxima instead of L ray-march steps.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from rewag_ros.base.errors import GeometryError
from rewag_ros.sim import materials as M
from rewag_ros.sim.config import Conditions, SatelliteConfig
from rewag_ros.sim.hashing import hash_u64
from rewag_ros.sim.raster import ChunkPool


def _shift(a: np.ndarray, dy: int, dx: int, fill: float) -> np.ndarray:
    """``out[r, c] = a[r + dy, c + dx]`` (``fill`` outside)."""
    out = np.full_like(a, fill)
    h, w = a.shape
    r0, r1 = max(0, -dy), min(h, h - dy)
    c0, c1 = max(0, -dx), min(w, w - dx)
    if r0 < r1 and c0 < c1:
        out[r0:r1, c0:c1] = a[r0 + dy:r1 + dy, c0 + dx:c1 + dx]
    return out


def shadow_field(height: np.ndarray, mpp: float, sun_azimuth_deg: float,
                 sun_elevation_deg: float, max_len_px: int) -> np.ndarray:
    """
    Height ``(H, W)`` the sun ray through each pixel must clear: max of occluders minus rise.

    A pixel at height ``h`` is in shadow where the field exceeds ``h``.
    """
    az = np.deg2rad(sun_azimuth_deg)
    v = np.array([np.cos(az), np.sin(az)])        # (row, col) step toward the sun, 1 px
    tan_e = np.tan(np.deg2rad(max(sun_elevation_deg, 1.0)))
    s = height.astype(np.float32)
    best = np.full_like(s, -np.inf)
    step, done = 1, 0
    cur = s
    while done < max_len_px:
        dr, dc = round(v[0] * step), round(v[1] * step)
        dist = np.hypot(dr, dc) * mpp
        if dist == 0:
            step *= 2
            continue
        shifted = _shift(cur, dr, dc, -np.inf) - np.float32(dist * tan_e)
        if done == 0:
            best = shifted
        else:
            best = np.maximum(best, shifted)
        cur = np.maximum(cur, shifted)
        done += step
        step *= 2
    return best


@lru_cache(maxsize=16)
def _gamma_lut(gamma: float) -> np.ndarray:
    return (((np.arange(256) / 255.0) ** (1.0 / gamma)) * 255.0).astype(np.float32)


@lru_cache(maxsize=16)
def _noise_block(h: int, w: int, std: float) -> np.ndarray:
    rng = np.random.default_rng(12345)
    return (rng.standard_normal((h + 64, w + 64, 3)) * std).astype(np.float32)


def apply_conditions(rgb: np.ndarray, cond: Conditions, noise_key: tuple) -> np.ndarray:
    """
    Colour response (gain, gamma) and sensor noise; float ``(H, W, 3)`` -> uint8.

    The noise is a fixed pattern shifted by an offset hashed from ``noise_key`` (cheap and
    deterministic).
    """
    x = rgb * np.asarray(cond.gain, np.float32)
    np.clip(x, 0.0, 255.0, out=x)
    if cond.gamma != 1.0:
        x = _gamma_lut(float(cond.gamma))[x.astype(np.uint8)]
    if cond.noise_std > 0:
        h, w = x.shape[:2]
        off = int(hash_u64(*noise_key) % np.uint64(64 * 64))
        block = _noise_block(h, w, float(cond.noise_std))
        x = x + block[off // 64:off // 64 + h, off % 64:off % 64 + w]
    x += 0.5
    np.clip(x, 0, 255, out=x)
    return x.astype(np.uint8)


def render_satellite(pool: ChunkPool, xmin: float, ymin: float, xmax: float, ymax: float,
                     px: int, cfg: SatelliteConfig, max_height_m: float = 90.0) -> np.ndarray:
    """North-up image ``(px, px, 3)`` uint8 of the box (row 0 = north, column 0 = west)."""
    if not (xmax > xmin and ymax > ymin) or px < 1:
        raise GeometryError(f'bad satellite window {(xmin, ymin, xmax, ymax)} at {px} px')
    cond = cfg.conditions
    sx, sy = (xmax - xmin) / px, (ymax - ymin) / px
    level = 1 if max(sx, sy) >= 4.0 * pool.mpp - 1e-9 else 0     # coarse chunks for overviews
    ss = int(np.clip(np.round(max(sx, sy) / pool.level_mpp(level)), 1, 4))  # supersample
    n = px * ss
    mx, my = sx / ss, sy / ss
    mpp = 0.5 * (mx + my)
    tan_e = np.tan(np.deg2rad(max(cond.sun_elevation_deg, 1.0)))
    shadow_m = min(cfg.max_shadow_m, max_height_m / tan_e)
    az = np.deg2rad(cond.sun_azimuth_deg)
    ex = int(np.ceil(shadow_m * abs(np.sin(az)) / mx))     # margin columns toward the sun
    ey = int(np.ceil(shadow_m * abs(np.cos(az)) / my))
    c0, c1 = (0, ex) if np.sin(az) >= 0 else (ex, 0)       # (west, east) margins
    r0, r1 = (0, ey) if np.cos(az) >= 0 else (ey, 0)       # (south, north) margins
    xs = xmin + (np.arange(-c0, n + c1) + 0.5) * mx
    ys = ymin + (np.arange(-r0, n + r1) + 0.5) * my
    lk = pool.lookup(xs[0], ys[0], xs[-1], ys[-1], level)
    # shadows on a 2x coarser grid (4x fewer samples), compared with full-resolution heights
    xx, yy = np.meshgrid(xs[::2], ys[::2])
    field = shadow_field(pool.height_flat[pool.flat_index(xx, yy, lk)], 2 * mpp,
                         cond.sun_azimuth_deg, cond.sun_elevation_deg,
                         int(np.ceil(shadow_m / (2 * mpp))))
    field = np.repeat(np.repeat(field, 2, axis=0), 2, axis=1)[r0:r0 + n, c0:c0 + n]
    xx, yy = np.meshgrid(xs[c0:c0 + n], ys[r0:r0 + n])
    idx = pool.flat_index(xx, yy, lk)
    height = pool.height_flat[idx]
    sh = field > height + 0.05
    mat = pool.mat_flat[idx]
    rgb = pool.top_flat[idx].astype(np.float32)
    rgb *= M.season_tint(cond.season)[mat]
    # Lambert shading of sloped surfaces (tree crowns) with the sun direction
    gy, gx = np.gradient(height, my, mx)
    sun = np.array([np.sin(az) * np.cos(np.deg2rad(cond.sun_elevation_deg)),
                    np.cos(az) * np.cos(np.deg2rad(cond.sun_elevation_deg)),
                    np.sin(np.deg2rad(cond.sun_elevation_deg))], np.float32)
    lam = (-gx * sun[0] - gy * sun[1] + sun[2]) / np.sqrt(gx * gx + gy * gy + 1.0) / sun[2]
    light = np.clip(lam, 0.35, 1.3) * np.where(sh, 1.0 - cond.shadow_strength, 1.0)
    rgb *= light[..., None].astype(np.float32)
    if ss > 1:
        rgb = rgb.reshape(px, ss, px, ss, 3).mean(axis=(1, 3))
    key = (cfg.seed, round(xmin * 100), round(ymin * 100), round(xmax * 100), px)
    return apply_conditions(rgb[::-1], cond, key)
