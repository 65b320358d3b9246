"""The staged method's navigation: an error-state EKF and RTS smoother in ECEF over the
keyframes of the preprocessed survey (:func:`vgrav.pipeline.preprocess.ekf.run.run_ekf`), split
into its settings and state layout (``config``), dense loop helpers (``linalg``), the
mechanisation, transition and measurement models (``models``), the forward pass (``filter``) and
the smoother (``smoother``), all numba kernels with ``cache=True`` except ``run``.

numba's on-disk cache is checked against the source file of each cached function only, and it
freezes imported globals (the state layout constants) at compile time: after editing ``config``,
``linalg`` or ``models``, the cached ``filter`` and ``smoother`` kernels (and the along-track
kernel, which calls ``models.corrected_step``) still hold the old code until their own files
change or the cache is cleared (``__pycache__/*.nbi``, ``*.nbc``, or a new ``NUMBA_CACHE_DIR``).
"""
