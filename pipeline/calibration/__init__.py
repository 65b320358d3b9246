"""The analytic calibration of a redundant sensor block on a two-axis fixture (source sections
1.2-1.3): the least-squares systems and parameter recovery (``systems``), the estimator
(``estimator``), its predicted covariance (``covariance``), accuracy summaries (``accuracy``), the
optimal fixture tilt (``planning``) and a Monte Carlo of the whole procedure (``monte_carlo``). The
fixture and sensor model it inverts is :mod:`vgrav.surveys.fixture_model`; docs/calibration.md.
"""
