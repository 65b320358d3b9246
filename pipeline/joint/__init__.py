"""The joint method: one factor graph over every tack (``graph``), its Gauss-Newton solve on a
sparse linear system (``linear_system``, ``sparse_ldl``, ``solver``), the selected covariances
(``covariance``), and the method from preprocessed data to a solution
(:func:`vgrav.pipeline.joint.method.run_joint`)."""
