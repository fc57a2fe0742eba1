"""Surface materials of the 2.5D world: ids, albedo colours, texture amplitude, season tints."""

from __future__ import annotations

import numpy as np

GRASS, DIRT, WATER, SIDEWALK, ROAD, ROAD_MAIN, MARK_WHITE, MARK_YELLOW = range(8)
PARKING, PLAZA, BUILDING, ROOFTOP, TREE, CAR, SAND = range(8, 15)
NUM_MATERIALS = 15
NAMES = ('grass', 'dirt', 'water', 'sidewalk', 'road', 'road_main', 'mark_white', 'mark_yellow',
         'parking', 'plaza', 'building', 'rooftop', 'tree', 'car', 'sand')

ALBEDO = np.array([
    (92, 128, 62), (140, 120, 92), (52, 84, 104), (168, 164, 156), (86, 86, 90),
    (70, 70, 74), (228, 228, 222), (222, 190, 60), (98, 98, 100), (176, 166, 150),
    (150, 150, 150), (180, 180, 176), (58, 96, 48), (160, 40, 40), (196, 180, 140),
], dtype=np.float32)
# relative per-pixel texture amplitude
TEXTURE = np.array([0.16, 0.14, 0.05, 0.06, 0.07, 0.07, 0.03, 0.03, 0.07, 0.08, 0.04, 0.05,
                    0.18, 0.02, 0.08], dtype=np.float32)
# materials whose image is a vertical face in a ground view (the rest are ground surfaces)
RAISED = np.zeros(NUM_MATERIALS, dtype=bool)
RAISED[[BUILDING, ROOFTOP, TREE, CAR]] = True
VEGETATION = np.zeros(NUM_MATERIALS, dtype=bool)
VEGETATION[[GRASS, TREE]] = True

ROOF_PALETTE = np.array([(120, 118, 114), (150, 146, 140), (96, 92, 90), (160, 84, 64),
                         (134, 74, 58), (176, 170, 160), (84, 90, 96), (118, 104, 88)],
                        dtype=np.float32)
FACADE_PALETTE = np.array([(196, 186, 168), (170, 160, 146), (210, 204, 192), (150, 110, 90),
                           (126, 128, 132), (184, 150, 116), (222, 214, 190), (100, 104, 112)],
                          dtype=np.float32)
TREE_PALETTE = np.array([(56, 92, 44), (70, 104, 52), (46, 78, 40), (84, 110, 58)],
                        dtype=np.float32)
CAR_PALETTE = np.array([(200, 200, 204), (30, 30, 34), (150, 30, 30), (40, 60, 120),
                        (120, 124, 128), (220, 220, 220), (60, 90, 60), (180, 150, 60)],
                       dtype=np.float32)

_SEASON_TINTS = {
    'summer': {GRASS: (1.0, 1.0, 1.0), TREE: (1.0, 1.0, 1.0)},
    'spring': {GRASS: (1.02, 1.1, 0.86), TREE: (1.06, 1.14, 0.86)},
    'autumn': {GRASS: (1.2, 1.0, 0.8), TREE: (1.7, 1.0, 0.62)},
    'winter': {GRASS: (1.45, 1.08, 1.05), TREE: (1.3, 0.95, 0.95)},
}


def season_tint(season: str) -> np.ndarray:
    """Per-material RGB multipliers ``(NUM_MATERIALS, 3)`` for a season."""
    from rewag_ros.base.errors import check_registry
    tints = check_registry(_SEASON_TINTS, season, 'season')
    out = np.ones((NUM_MATERIALS, 3), dtype=np.float32)
    for mat, rgb in tints.items():
        out[mat] = rgb
    return out
