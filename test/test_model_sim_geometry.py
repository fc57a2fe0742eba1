"""The training crop (from a panorama) and the inference crop (from the camera) agree."""

import numpy as np

from rewag_ros.base.frames import bearing_deg_to_yaw
from rewag_ros.model import ModelConfig, panorama_crop
from rewag_ros.model.preprocess import ground_crop_uint8
from rewag_ros.sim.world import World


def test_panorama_crop_matches_pinhole_camera():
    """Same place and heading: pano crop ~= prepare_ground(camera image, K) in the simulator."""
    world = World.procedural(seed=1, size_km=0.5)
    net = world.road_network()
    a, b = net.segments()
    x, y = (a[len(a) // 2] + b[len(a) // 2]) / 2.0
    cfg = ModelConfig()
    pano = world.render_panorama(float(x), float(y))
    for bearing in (30.0, 250.0):
        crop = panorama_crop(pano, bearing, cfg).astype(np.float32)
        cam = world.render_ground(float(x), float(y), float(bearing_deg_to_yaw(bearing)))
        view = ground_crop_uint8(cam, world.camera_matrix(), cfg).astype(np.float32)
        same = np.abs(crop - view).mean()
        # A wrong heading (rotated by 90 deg) must look clearly different.
        other = panorama_crop(pano, bearing + 90.0, cfg).astype(np.float32)
        assert same < 12.0, same
        assert np.abs(other - view).mean() > 1.5 * same
