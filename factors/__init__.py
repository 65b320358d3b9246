"""The graph's GTSAM side: variable keys, factors, their vectorised linearisation and the map grid.

The earth model they use is the sub-package :mod:`vgrav.factors.earth` (no GTSAM). Knows physics
and GTSAM, nothing about files.
"""
