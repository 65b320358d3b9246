"""One fixture session calibrated as ``vgrav calibrate`` does it: options resolved, estimated,
checked.

:func:`calibrate_session` is the single path from a read fixture folder
(:class:`vgrav.surveys.fixture.FixtureData`) to a checked :class:`BlockEstimate`: the command
uses it, and so do the tests that check ``vgrav calibrate plan`` against the calibration it
plans. Bad input (a design the method cannot solve, a check that fails) raises
:class:`~vgrav.surveys.errors.InputError`, never a numerical exception.
"""

from __future__ import annotations

import numpy as np

from vgrav.pipeline.calibration.checks import check_estimate
from vgrav.pipeline.calibration.estimator import (
    BlockEstimate,
    estimate_block,
    resolve_nonlinearity,
)
from vgrav.pipeline.calibration.systems import ConditioningError
from vgrav.surveys.errors import ErrorCollector, InputError
from vgrav.surveys.fixture_checks import FixtureChecks

__all__ = ["calibrate_session"]


def calibrate_session(data, *, nonlinearity: str = "auto", weighting: str = "ls",
                      max_condition: float = 1e10, checks: FixtureChecks | None = None,
                      ) -> tuple[BlockEstimate, list[str]]:
    """Calibrate the block of one fixture session and check the result.

    Parameters
    ----------
    data : FixtureData
        A fixture folder as read by :func:`vgrav.surveys.fixture.read_fixture`.
    nonlinearity : {"auto", "estimate", "fix"}
        :func:`~vgrav.pipeline.calibration.estimator.resolve_nonlinearity`.
    weighting : {"ls", "wls"}
        (6) or (3); "wls" needs the ``[errors]`` table.
    max_condition : float
        Largest accepted condition number of the column-scaled ``B^T B``.
    checks : FixtureChecks, optional
        Thresholds of the plausibility checks.

    Returns
    -------
    (BlockEstimate, list of str)
        The estimate and the warnings of the checks (the reader's warnings not included).

    Raises
    ------
    InputError
        The design does not determine the parameters, or a check failed.
    """
    checks = checks or FixtureChecks()
    where = str(data.path) if data.path is not None else "fixture session"
    if weighting == "wls" and data.errors is None:
        raise InputError(f"{where}/fixture.toml: --weighting wls needs the error statistics: "
                         "add an [errors] table")
    nonlin = resolve_nonlinearity(nonlinearity, data.kind)
    try:
        est = estimate_block(data.design, data.u0, data.u180, nonlinearity=nonlin,
                             weighting=weighting, errors=data.errors,
                             max_condition=max_condition)
    except ConditioningError as exc:
        raise InputError(f"{where}: {exc}") from None
    except (np.linalg.LinAlgError, FloatingPointError) as exc:
        raise InputError(f"{where}: the readings do not determine the parameters ({exc}): "
                         "a dead or disconnected sensor?") from None
    errors = ErrorCollector()
    warnings: list[str] = []
    check_estimate(data, est, checks, errors, warnings)
    errors.raise_if_any()
    return est, warnings
