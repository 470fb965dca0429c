"""``python -m qeelgs_ros.node``: run the node."""

from .qeelgs_node import main

main()
