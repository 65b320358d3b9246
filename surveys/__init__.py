"""Survey folders: reader, validator, the survey and fixture simulators and the bundled scenarios.

Knows files and units, nothing about graphs: imports only itself and the earth model
(:mod:`vgrav.factors.earth`).
"""
