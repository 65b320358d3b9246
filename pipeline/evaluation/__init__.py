"""Evaluation against a simulation's truth: reading the truth folder (``truth``) and the errors
of the products against it (``metrics``); ``vgrav evaluate`` (:mod:`vgrav.pipeline.evaluate`) is
the command on top."""
