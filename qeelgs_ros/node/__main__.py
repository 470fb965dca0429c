"""``python -m qeelgs_ros.node``: run the node."""

import sys

from .main import main

sys.exit(main())
