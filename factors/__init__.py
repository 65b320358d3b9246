"""Earth model (ellipsoids, frames, normal gravity, tides, water) and the graph's factors.

Knows physics and GTSAM, nothing about files.
"""
