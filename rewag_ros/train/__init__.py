"""Training and pair-evaluation of the pose-aware Siamese network (ROS-free)."""
