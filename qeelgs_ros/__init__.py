"""ROS 2 node and command-line tools of qeelgs."""
