"""The joint method: one factor graph over every tack (``graph``), its Gauss-Newton solve on a
sparse linear system (``linear_system``, ``sparse_ldl``, ``solver``), the selected covariances
(``covariance``), the field model's statistics fitted to the survey (``field_prior`` on the
knots, ``marginal_likelihood`` on the data's information on the field, ``field_block``) and
their own uncertainty in the sigmas (``statistics_uncertainty``), and the method from
preprocessed data to a solution (:func:`vgrav.pipeline.joint.method.run_joint`)."""
