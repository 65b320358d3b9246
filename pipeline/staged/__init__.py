"""The staged (conventional) method: EKF + RTS navigation, along-track gravity per line
(``along_track``), crossover levelling and gridding
(:func:`vgrav.pipeline.staged.method.run_staged`), its settings (``config``), and the per-line
along-track values the joint method writes for the crossover QA (``line_values``)."""
