"""The preprocessing stage: from a loaded survey to arrays on keyframes (calibrated and resampled
IMU increments, stationary periods and alignment, binned and screened aiding rows, dead-reckoned
initial values, lines, tides; :func:`vgrav.pipeline.preprocess.prepare.prepare`), one small
module per step, and the staged method's navigation filter on those keyframes (``ekf``)."""
