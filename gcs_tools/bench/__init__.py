"""Benchmarks that print their figures: loop speed and jitter, MAVLink latency, robustness under floods and loss."""
