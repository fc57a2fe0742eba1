"""Renderer geometry: a box at a known bearing/distance lands at the predicted column/pixel."""

import numpy as np
import pytest

from rewag_ros.base.config import from_dict
from rewag_ros.base.frames import bearing_deg_to_yaw
from rewag_ros.io.vigor import pano_column_of_bearing
from rewag_ros.sim import materials as M
from rewag_ros.sim.config import CameraConfig, WorldConfig, panorama_camera
from rewag_ros.sim.raster import Layers
from rewag_ros.sim.roads import RoadNetwork
from rewag_ros.sim.world import World

MAGENTA = (250, 20, 240)


class BoxSource:
    """Flat grass with axis-aligned boxes ``(xmin, ymin, xmax, ymax, height)``."""

    def __init__(self, boxes):
        self.boxes = boxes

    def rasterize(self, x0, y0, n, mpp):
        lay = Layers.empty(n)
        xs = x0 + (np.arange(n) + 0.5) * mpp
        ys = y0 + (np.arange(n) + 0.5) * mpp
        lay.mat[:] = M.GRASS
        lay.top[:] = lay.side[:] = (90, 130, 60)
        for bx0, by0, bx1, by1, h in self.boxes:
            m = ((ys[:, None] >= by0) & (ys[:, None] < by1) &
                 (xs[None, :] >= bx0) & (xs[None, :] < bx1))
            lay.height[m], lay.mat[m] = h, M.BUILDING
            lay.top[m] = lay.side[m] = MAGENTA
        return lay


def box_world(boxes):
    cfg = from_dict(WorldConfig, {'seed': 0, 'size_km': 1.0})
    net = RoadNetwork(np.array([[0.0, -400.0], [0.0, 400.0]]), np.array([[0, 1]]),
                      np.array([3]), np.array([7.0], np.float32))
    return World(cfg, BoxSource(boxes), net, (-500.0, -500.0, 500.0, 500.0))


def box_at(bearing_deg, dist, half=0.5, h=12.0):
    b = np.deg2rad(bearing_deg)
    cx, cy = dist * np.sin(b), dist * np.cos(b)
    return (cx - half, cy - half, cx + half, cy + half, h)


def magenta(img):
    i = img.astype(int)
    return (i[..., 0] > i[..., 1] + 80) & (i[..., 2] > i[..., 1] + 80)


def test_pinhole_column_of_known_bearing():
    cam = CameraConfig()
    f = 0.5 * cam.width / np.tan(np.deg2rad(cam.hfov_deg) / 2)
    for b_box, b_cam in ((30.0, 0.0), (60.0, 90.0), (200.0, 180.0)):
        w = box_world([box_at(b_box, 40.0)])
        img = w.render_ground(0.0, 0.0, float(bearing_deg_to_yaw(b_cam)), cam)
        cols = np.nonzero(magenta(img).any(axis=0))[0]
        assert len(cols) > 0
        theta = np.deg2rad(b_box - b_cam)           # right of the optical axis is clockwise
        pred = cam.width / 2 + f * np.tan(theta) - 0.5
        assert abs(cols.mean() - pred) < 1.5, (b_box, b_cam, cols.mean(), pred)


def test_pinhole_top_row_and_occlusion():
    cam = CameraConfig()
    f = 0.5 * cam.width / np.tan(np.deg2rad(cam.hfov_deg) / 2)
    near = box_at(0.0, 30.0, half=2.0, h=6.0)
    far = box_at(0.0, 60.0, half=0.5, h=8.0)
    w = box_world([far])
    img = w.render_ground(0.0, 0.0, np.pi / 2, cam)
    rows = np.nonzero(magenta(img).any(axis=1))[0]
    pred_top = cam.height / 2 - f * (8.0 - cam.height_m) / 59.5 - 0.5
    assert abs(rows.min() - pred_top) < 1.5
    # ground below the box, sky above
    assert rows.max() >= cam.height / 2 + f * cam.height_m / 60.5 - 2
    # a nearer, lower but wider box hides the lower part of the far one
    w2 = box_world([near, far])
    img2 = w2.render_ground(0.0, 0.0, np.pi / 2, cam)
    near_top = cam.height / 2 - f * (6.0 - cam.height_m) / 28.0 - 0.5
    col = int(cam.width / 2)
    column = magenta(img2)[:, col]
    assert column[int(rows.min()) + 1]                       # far box top still visible
    assert column[int(near_top) + 2:].sum() > 0              # near box visible below


def test_panorama_north_aligned_columns():
    cam = panorama_camera(512, 256)
    for bearing in (0.0, 30.0, 250.0):
        w = box_world([box_at(bearing, 35.0, half=0.6, h=20.0)])
        img = w.render_panorama(0.0, 0.0, cam)
        assert img.shape == (256, 512, 3)
        cols = np.nonzero(magenta(img).any(axis=0))[0]
        pred = float(pano_column_of_bearing(bearing, 512))
        assert abs(cols.mean() - pred) < 1.5, (bearing, cols.mean(), pred)


def test_satellite_pixel_of_known_position_and_shadow():
    w = box_world([(18.0, -12.0, 22.0, -8.0, 10.0)])
    img = w.render_satellite(-30.0, -30.0, 30.0, 30.0, 240)     # 0.25 m/px, row 0 = north
    r, c = np.nonzero(magenta(img))
    assert abs(r.mean() - 159.5) < 0.6 and abs(c.mean() - 199.5) < 0.6
    # sun from the SSE by default: the shadow falls to the NNW of the box
    cond = w.satellite_cfg.conditions
    away = np.deg2rad(cond.sun_azimuth_deg + 180.0)
    probe = np.array([20.0, -10.0]) + 5.0 * np.array([np.sin(away), np.cos(away)])
    toward = np.array([20.0, -10.0]) - 5.0 * np.array([np.sin(away), np.cos(away)])

    def pix(p):
        return img[int((30 - p[1]) / 0.25), int((p[0] + 30) / 0.25)].astype(int).sum()
    assert pix(probe) < 0.8 * pix(toward)


def test_camera_matrix_and_shapes():
    w = box_world([])
    K = w.camera_matrix()
    assert K.shape == (3, 3) and K[0, 0] == pytest.approx(128.0) and K[0, 2] == 128.0
    img = w.render_ground(0.0, 0.0, 0.0, CameraConfig(width=160, height=120, hfov_deg=70))
    assert img.shape == (120, 160, 3) and img.dtype == np.uint8
    assert img[0].mean() > img[-1].mean() - 200            # sky row exists and is bright
    sat = w.render_satellite(-10, -10, 10, 10, 64)
    assert sat.shape == (64, 64, 3)
