"""
Ground-level camera renderer: vectorised column ray marching through the 2.5D height field.

For every image column a ray is marched outward in growing steps; each sample is a vertical
column of the height field, projected to the image row of its top. Front-to-back occlusion is a
running minimum of those rows, and every pixel takes the first sample whose top reaches above it
(one ``searchsorted`` for all columns). Ground pixels are then re-sampled at their exact ground
intersection (sharp road markings), vertical faces get facade shading and window rows.

Pinhole: column ``u`` looks ``atan((u + 0.5 - W/2) / f)`` to the right of the optical axis,
``f = W/2 / tan(hfov/2)``, rows are level at ``H/2`` (principal point at the image centre).
Equirectangular: north at the centre column, bearing growing to the right (`rewag_ros.io.vigor`),
row ``v`` at elevation ``(H/2 - v - 0.5) * pi / H``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from rewag_ros.io.vigor import pano_bearing_of_column
from rewag_ros.sim import materials as M
from rewag_ros.sim.config import CameraConfig
from rewag_ros.sim.raster import ChunkPool, Lookup
from rewag_ros.sim.satellite import apply_conditions

WINDOW_RGB = np.array([62, 78, 96], np.float32)
SLOPE_CLIP = 60.0  # |height / distance| beyond this is treated as vertical


def camera_matrix(cam: CameraConfig) -> np.ndarray:
    """Pinhole intrinsics ``K (3, 3)`` of a camera (square pixels, centred principal point)."""
    f = 0.5 * cam.width / np.tan(np.deg2rad(cam.hfov_deg) / 2.0)
    return np.array([[f, 0.0, cam.width / 2.0], [0.0, f, cam.height / 2.0], [0.0, 0.0, 1.0]])


@lru_cache(maxsize=8)
def _geometry(cam: CameraConfig) -> dict:
    """Per-camera constants: sample distances, row slopes, sky, searchsorted queries."""
    d = [0.3]
    while d[-1] < cam.max_distance_m:
        d.append(d[-1] + max(cam.near_step_m, cam.step_growth * d[-1]))
    d = np.array(d, np.float64)
    step = np.diff(d, append=d[-1] + (d[-1] - d[-2]))
    W, H, S = cam.width, cam.height, len(d)
    rows = np.arange(H) + 0.5
    if cam.model == 'pinhole':
        f = camera_matrix(cam)[0, 0]
        slope = (H / 2.0 - rows) / f                         # height gain per metre of depth
        elev = np.arctan(slope)
        lateral = (np.arange(W) + 0.5 - W / 2.0) / f         # right per metre of depth
    else:
        elev = (H / 2.0 - rows) * np.pi / H
        slope = np.tan(np.clip(elev, -1.5, 1.5))
        lateral = None
    top = np.asarray(cam.sky_top, np.float32)
    hor = np.asarray(cam.sky_horizon, np.float32)
    k = np.clip(elev / np.deg2rad(50.0), 0.0, 1.0)[:, None] ** 0.7
    sky = (hor[None] * (1 - k) + top[None] * k).astype(np.float32)   # (H, 3)
    offs = np.arange(W, dtype=np.float64)[:, None] * (2 * SLOPE_CLIP + 4)
    queries = (np.clip(slope, -SLOPE_CLIP + 1, SLOPE_CLIP - 1)[None] + offs).ravel()
    lod = cam.lod_distance_m
    n_fine = int(np.searchsorted(d, lod)) if lod > 0 else S
    pix = np.arange(W * H)
    return {'d': d.astype(np.float32), 'inv_d': (1.0 / d).astype(np.float32),
            'step': step.astype(np.float32), 'slope': slope.astype(np.float32),
            'lateral': lateral, 'sky': np.tile(sky, (W, 1)), 'W': W, 'H': H, 'S': S,
            'offs': offs, 'queries': queries, 'n_fine': n_fine,
            'pix_col': pix // H, 'pix_row': pix % H, 'col_start': np.arange(W) * S}


class _Index:
    """World point -> pool flat index, choosing the fine or coarse level by distance."""

    def __init__(self, pool: ChunkPool, fine: Lookup | None, coarse: Lookup | None):
        self.pool, self.fine, self.coarse = pool, fine, coarse

    def __call__(self, x: np.ndarray, y: np.ndarray, far: np.ndarray | None) -> np.ndarray:
        if self.coarse is None or far is None or not far.any():
            return self.pool.flat_index(x, y, self.fine or self.coarse)
        if self.fine is None or far.all():
            return self.pool.flat_index(x, y, self.coarse)
        out = np.empty(x.shape, np.int64)
        out[~far] = self.pool.flat_index(x[~far], y[~far], self.fine)
        out[far] = self.pool.flat_index(x[far], y[far], self.coarse)
        return out


def _box(pool: ChunkPool, sx, sy, x, y, level: int, pad: float = 4.0) -> Lookup:
    return pool.lookup(min(float(sx.min()), x) - pad, min(float(sy.min()), y) - pad,
                       max(float(sx.max()), x) + pad, max(float(sy.max()), y) + pad, level)


def render_view(pool: ChunkPool, x: float, y: float, yaw: float, cam: CameraConfig,
                key: int = 0) -> np.ndarray:
    """
    Image ``(H, W, 3)`` uint8 seen from ``(x, y)`` at ``cam.height_m``.

    Pinhole cameras look along ENU ``yaw`` (rad); equirectangular ones are north-aligned and
    ignore ``yaw``. ``key`` varies the sensor-noise pattern.
    """
    g = _geometry(cam)
    W, H, S, k = g['W'], g['H'], g['S'], g['n_fine']
    d, hc = g['d'], np.float32(cam.height_m)
    if cam.model == 'pinhole':
        fwd = np.array([np.cos(yaw), np.sin(yaw)])
        right = np.array([np.sin(yaw), -np.cos(yaw)])
        dirs = fwd[None] + g['lateral'][:, None] * right[None]          # (W, 2) per unit depth
    else:
        yaw_u = np.pi / 2.0 - np.deg2rad(pano_bearing_of_column(np.arange(W), W))
        dirs = np.stack([np.cos(yaw_u), np.sin(yaw_u)], 1)              # (W, 2) unit
    dirs = dirs.astype(np.float32)
    sx = np.float32(x) + dirs[:, 0:1] * d[None]                           # (W, S)
    sy = np.float32(y) + dirs[:, 1:2] * d[None]
    fine = _box(pool, sx[:, :k], sy[:, :k], x, y, 0) if k > 0 else None
    coarse = _box(pool, sx[:, k:], sy[:, k:], x, y, 1, 8.0) if k < S else None
    index = _Index(pool, fine, coarse)
    idx = np.empty((W, S), np.int64)
    if k > 0:
        idx[:, :k] = pool.flat_index(sx[:, :k], sy[:, :k], fine)
    if k < S:
        idx[:, k:] = pool.flat_index(sx[:, k:], sy[:, k:], coarse)
    h = pool.height_flat[idx]
    # occlusion: the running max of the sample-top slopes vs each row's ray slope
    t = (h - hc) * g['inv_d'][None]
    cm = np.maximum.accumulate(t, axis=1)
    np.clip(cm, -SLOPE_CLIP, SLOPE_CLIP, out=cm)
    keys = (cm + g['offs']).ravel()
    local = np.searchsorted(keys, g['queries'], 'left') - np.repeat(g['col_start'], H)
    hit = local < S
    local = np.minimum(local, S - 1)
    gi = g['pix_col'] * S + local                                          # (W*H,) sample
    sidx = idx.ravel()[gi]
    mat_s = pool.mat_flat[sidx]
    raised = hit & M.RAISED[mat_s]
    img = g['sky'].copy()                                                  # (W*H, 3)
    tint = M.season_tint(cam.conditions.season)
    fog_rgb = np.asarray(cam.sky_horizon, np.float32)
    fog_k = np.float32(cam.fog) / np.float32(cam.max_distance_m) ** 1.5
    slope = g['slope']
    # --- ground: exact intersection of the pixel ray with z = 0 ---------------------------
    pg = np.flatnonzero(hit & ~raised)
    gc, gr = g['pix_col'][pg], g['pix_row'][pg]
    dg = np.minimum(hc / np.maximum(-slope[gr], 1e-4), d[local[pg]])
    gx = np.float32(x) + dirs[gc, 0] * dg
    gy = np.float32(y) + dirs[gc, 1] * dg
    gidx = index(gx, gy, dg >= cam.lod_distance_m if coarse is not None else None)
    gm = pool.mat_flat[gidx]
    ok_exact = ~M.RAISED[gm]
    gidx = np.where(ok_exact, gidx, sidx[pg])
    gm = np.where(ok_exact, gm, mat_s[pg])
    col = pool.top_flat[gidx].astype(np.float32) * tint[gm]
    fog = (fog_k * dg ** 1.5)[:, None]
    img[pg] = col * (1 - fog) + fog_rgb * fog
    # --- vertical faces: facades, tree crowns, cars ----------------------------------------
    pr = np.flatnonzero(raised)
    rc, rr, li = g['pix_col'][pr], g['pix_row'][pr], local[pr]
    si, ms = sidx[pr], mat_s[pr]
    ds = d[li]
    hs = pool.height_flat[si]
    zp = hc + ds * slope[rr]
    px, py = sx[rc, li], sy[rc, li]
    dx, dy = dirs[rc, 0], dirs[rc, 1]
    far = (li >= k) if coarse is not None else None
    delta = g['step'][li] + np.where(li >= k, np.float32(1.2), np.float32(0.3))
    sgx, sgy = np.sign(dx), np.sign(dy)
    hx = pool.height_flat[index(px - sgx * delta, py, far)]
    hy = pool.height_flat[index(px, py - sgy * delta, far)]
    ex, ey = hx < hs - 0.5, hy < hs - 0.5
    nrm = np.hypot(dx, dy)
    nx = np.where(ex & ~ey, -sgx, np.where(ey & ~ex, 0.0, -dx / nrm))
    ny = np.where(ey & ~ex, -sgy, np.where(ex & ~ey, 0.0, -dy / nrm))
    cond = cam.conditions
    saz, sel = np.deg2rad(cond.sun_azimuth_deg), np.deg2rad(cond.sun_elevation_deg)
    lam = np.maximum(0.0, nx * np.sin(saz) + ny * np.cos(saz)) * np.cos(sel)
    light = (0.58 + 0.62 * lam).astype(np.float32)
    col = pool.side_flat[si].astype(np.float32) * tint[ms] * light[:, None]
    bld = ms == M.BUILDING
    if np.any(bld):
        u = np.where(np.abs(nx) > np.abs(ny), py, px)
        fz = np.mod(zp, 3.2) / 3.2
        fu = np.mod(u, 2.6) / 2.6
        win = bld & (fz > 0.3) & (fz < 0.75) & (fu > 0.22) & (fu < 0.78) & (zp > 1.2) & \
            (zp < hs - 1.0)
        col[win] = col[win] * 0.3 + WINDOW_RGB * light[win, None] * 0.7
    tree = ms == M.TREE
    if np.any(tree):
        lkey = (np.floor(px[tree] * 4.0).astype(np.int64) * 7
                + np.floor(py[tree] * 4.0).astype(np.int64) * 11 + rr[tree] * 13)
        leaf = np.mod(lkey, 17) / 17.0  # position-based, not slot-based: deterministic
        col[tree] *= (0.75 + 0.45 * leaf.astype(np.float32))[:, None]
    fog = (fog_k * ds ** 1.5)[:, None]
    img[pr] = col * (1 - fog) + fog_rgb * fog
    out = img.reshape(W, H, 3).transpose(1, 0, 2)
    nkey = (cam.seed, round(x * 100), round(y * 100), round(yaw * 1000), key)
    return np.ascontiguousarray(apply_conditions(out, cond, nkey))
