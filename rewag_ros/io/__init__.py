"""Reading and writing data: rosbag2 drives, the VIGOR pair layout, georeferenced imagery, OSM."""
