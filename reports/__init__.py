"""The survey QA report: crossovers.csv, statistics, figures and report.html (the crossover
computations themselves are :mod:`vgrav.pipeline.crossovers`)."""
