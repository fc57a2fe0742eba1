"""Contact sheets: the wedge geometry and a PNG a person can look at."""

import matplotlib.image as mpimg
import numpy as np
import pytest
from sim_drive_helpers import IMAGE_W, K_TEST, write_test_drive

from rewag_ros.base.errors import BagError
from rewag_ros.io.bag_reader import read_drive
from rewag_ros.sim.contact_sheet import (
    ContactSheetConfig,
    camera_wedge,
    hfov_from_K,
    render_contact_sheet,
    tiled_satellite,
)


def _satellite(xmin, ymin, xmax, ymax, px):
    """Grey roads on a 100 m grid over green, north-up (row 0 = ymax)."""
    x = np.linspace(xmin, xmax, px)
    y = np.linspace(ymax, ymin, px)
    gx, gy = np.meshgrid(x, y)
    road = (np.abs((gx + 50) % 100 - 50) < 4) | (np.abs((gy + 50) % 100 - 50) < 4)
    img = np.empty((px, px, 3), np.uint8)
    img[...] = (40, 120, 40)
    img[road] = (128, 128, 128)
    return img


def test_wedge_spans_the_field_of_view_around_the_heading():
    poly = camera_wedge(10.0, 20.0, np.pi / 2, 90.0, 25.0)
    assert np.allclose(poly[0], [10.0, 20.0]) and np.allclose(poly[-1], [10.0, 20.0])
    rel = poly[1:-1] - [10.0, 20.0]
    assert np.allclose(np.linalg.norm(rel, axis=1), 25.0)
    ang = np.rad2deg(np.arctan2(rel[:, 1], rel[:, 0]))
    assert ang.min() == pytest.approx(45.0) and ang.max() == pytest.approx(135.0)  # north
    assert hfov_from_K(K_TEST, IMAGE_W) == pytest.approx(90.0)


def test_contact_sheet_png(tmp_path):
    drive = write_test_drive(tmp_path / 'drive', length_m=250.0)
    bag = read_drive(drive.path)
    out = render_contact_sheet(bag, _satellite, tmp_path / 'sheet.png',
                               ContactSheetConfig(n_frames=3, map_px=256, tile_px=96, dpi=60))
    img = mpimg.imread(out)
    assert img.ndim == 3 and img.shape[0] > 300 and img.shape[1] > 600
    rgb = img[..., :3]
    # The satellite background and the yellow route/wedges are visible.
    green = np.all(np.abs(rgb - np.array([40, 120, 40]) / 255) < 0.03, axis=2).mean()
    yellow = ((rgb[..., 0] > 0.8) & (rgb[..., 1] > 0.8) & (rgb[..., 2] < 0.35)).mean()
    assert green > 0.05 and yellow > 0.001
    with pytest.raises(BagError):
        render_contact_sheet(read_drive(drive.path, load_images=False), _satellite,
                             tmp_path / 'x.png')


def _pixel_centre_satellite(xmin, ymin, xmax, ymax, px):
    """Colour = function of the pixel-centre coordinates (so blocks must stitch exactly)."""
    x = xmin + (np.arange(px) + 0.5) * (xmax - xmin) / px
    y = ymax - (np.arange(px) + 0.5) * (ymax - ymin) / px
    gx, gy = np.meshgrid(x, y)
    return np.stack([np.floor(gx) % 256, np.floor(gy) % 256, np.zeros_like(gx)],
                    -1).astype(np.uint8)


def test_tiled_satellite_stitches_blocks_exactly():
    direct = _pixel_centre_satellite(-100.0, -50.0, 200.0, 250.0, 300)
    render = tiled_satellite(_pixel_centre_satellite, block_px=128)
    tiled = render(-100.0, -50.0, 200.0, 250.0, 300)
    assert tiled.shape == direct.shape
    assert (tiled == direct).all(axis=2).mean() > 0.99
