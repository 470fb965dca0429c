"""Monte Carlo validation: the checks behind ``qeelgs validate`` and ``~/validate``."""
