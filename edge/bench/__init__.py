"""Benchmarks that run on the board (``prc-edge bench ...``)."""
