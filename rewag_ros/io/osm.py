"""
Reading OpenStreetMap: way geometry and tags of pyrosm frames, and the road classes used here.

Five road classes, widest first; `HIGHWAY_CLASS` maps an OSM ``highway`` value to one and
`ROAD_CLASS_WIDTH_M` gives its carriageway width. The simulator draws its roads with these
widths and the OSM road prior (`rewag_ros.maps.drivable.from_osm`) uses them where a way has
no ``width`` or ``lanes`` tag.
"""

from __future__ import annotations

import numpy as np

HIGHWAY_CLASS = {
    'motorway': 0, 'trunk': 0, 'primary': 1, 'secondary': 2, 'tertiary': 2,
    'residential': 3, 'unclassified': 3, 'living_street': 3, 'road': 3,
    'service': 4, 'track': 4, 'busway': 4,
}
ROAD_CLASS_WIDTH_M = np.array([20.0, 14.0, 10.0, 7.0, 4.5], dtype=np.float32)


def line_parts(geom) -> list[np.ndarray]:
    """Return the lon/lat vertices ``(K, 2)`` of each LineString of a (Multi)LineString."""
    parts = list(geom.geoms) if geom.geom_type.startswith('Multi') else [geom]
    return [np.asarray(g.coords)[:, :2] for g in parts if g.geom_type == 'LineString']


def tag_column(df, name):
    """Return the OSM tag column ``name`` of a pyrosm frame, or ``None`` per row without it."""
    return df[name] if name in df.columns else [None] * len(df)
