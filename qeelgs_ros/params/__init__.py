"""ROS 2 parameter files and the table of every parameter."""
