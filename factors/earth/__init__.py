"""The earth model: ellipsoids, geodesy, rotations, navigation outputs, normal gravity,
the disturbance components, tides and the water layer.

The base of the project: no GTSAM, nothing about files. The survey simulator
(:mod:`vgrav.surveys`) and the GTSAM factors (:mod:`vgrav.factors`) both build on it.
"""
