"""Survey folders: reader, validator, simulator and the bundled scenarios.

Knows files and units, nothing about graphs.
"""
