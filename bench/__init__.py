"""Benchmarks of the qeelgs engine; run them with ``python bench/run_all.py``."""
