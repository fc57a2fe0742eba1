# This represents an individual particle with weight produced by a particle filter

geometry_msgs/Pose pose

float64 weight
