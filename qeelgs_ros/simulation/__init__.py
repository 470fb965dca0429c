"""Path simulation of the sampled chain (numpy only, no ROS)."""
