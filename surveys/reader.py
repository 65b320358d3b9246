"""Load a survey folder (SURVEY_FORMAT.md, version 1) into typed in-memory objects.

:func:`load_survey` reads survey.toml, every table and the optional calibration.toml, checks them
all in one pass, and raises one :class:`~vgrav.surveys.errors.InputError` listing every problem
(one line each, naming the file, the row or key, and the value). The folder is only read, never
written.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from pathlib import Path

from vgrav.surveys import tables as T
from vgrav.surveys import time_checks as TC
from vgrav.surveys import validate as V
from vgrav.surveys.calibration_file import Calibration, load_calibration
from vgrav.surveys.check_options import CheckOptions, Finding
from vgrav.surveys.errors import ErrorCollector, InputError
from vgrav.surveys.folder_files import folder_problem, inspect
from vgrav.surveys.schema import SurveyConfig, parse_config
from vgrav.surveys.table_reader import resolve_file
from vgrav.surveys.tables import DepthTable, DvlTable, GnssTable, ImuTable, LinesTable
from vgrav.surveys.toml_file import load_toml

__all__ = ["Survey", "load_survey", "survey_folder"]

TOML_NAME = "survey.toml"
LINES_NAME = "lines.csv"
CALIBRATION_NAME = "calibration.toml"


@dataclass(frozen=True, eq=False)
class Survey:
    """A loaded, validated survey folder.

    Attributes
    ----------
    path : Path
        The survey folder.
    config : SurveyConfig
        survey.toml, one frozen dataclass per section; ``config.survey.sea_surface_height`` is
        a float or a loaded :class:`~vgrav.surveys.tables.SeaSurfaceTable` (``lon, lat, ssh``)
        or :class:`~vgrav.surveys.tables.SeaSurfaceSeries` (``t, ssh``);
        ``config.survey.reference_field`` is None or a loaded
        :class:`~vgrav.surveys.tables.ReferenceFieldTable`.
    imu : ImuIncrements | ImuRates | ImuRedundant or None
        None after :meth:`without_imu_samples`.
    depth, dvl, gnss : the sensor tables.
    lines : LinesTable or None
        None when lines.csv is absent (lines are then detected automatically).
    calibration : Calibration or None
    findings : tuple of Finding
        Gaps (with their times), coverage warnings, and, when loaded with ``strict=False``, the
        plausibility problems.
    """

    path: Path
    config: SurveyConfig
    imu: ImuTable
    depth: DepthTable
    dvl: DvlTable
    gnss: GnssTable
    lines: LinesTable | None
    calibration: Calibration | None
    findings: tuple[Finding, ...] = ()

    @property
    def warnings(self) -> tuple[Finding, ...]:
        return tuple(f for f in self.findings if f.level == "warning")

    def without_imu_samples(self) -> Survey:
        """The same survey with ``imu`` None, once the preprocessing has made the increments a
        solve uses (:func:`vgrav.pipeline.preprocess.prepare.prepare_for_solve`), so that the
        raw samples are not held through the solve (8 h at 200 Hz: 0.33 GB)."""
        return dataclasses.replace(self, imu=None)


def load_survey(path: str | os.PathLike, *, strict: bool = True,
                options: CheckOptions | None = None) -> Survey:
    """Read and validate a survey folder.

    Parameters
    ----------
    path : path-like
        The survey folder (or its survey.toml).
    strict : bool
        If True (default) plausibility problems (values that look like a unit mistake, see
        :class:`~vgrav.surveys.check_options.CheckOptions`) are errors; if False they become
        warnings in ``Survey.findings``. Structural problems are always errors.
    options : CheckOptions, optional
        Thresholds of the plausibility and gap checks.

    Returns
    -------
    Survey

    Raises
    ------
    InputError
        Every problem found, one line each.
    """
    folder = survey_folder(path)
    try:
        return _load(folder, strict, options or CheckOptions())
    except OSError as exc:  # unreadable file (permissions, I/O error)
        raise InputError(f"{exc.filename or folder}: cannot read ({exc.strerror or exc})") \
            from None


def survey_folder(path: str | os.PathLike) -> Path:
    """The survey folder named by ``path`` (the folder or its survey.toml), checked to be a
    folder (not missing, a link loop, a broken link or a file); nothing is created or read.

    Raises
    ------
    InputError
    """
    folder = Path(path)
    if folder.name == TOML_NAME and os.path.lexists(folder) and not folder.is_dir():
        folder = folder.parent
    why = folder_problem(folder)
    if why is not None:
        raise InputError(f"{path}: {why}")
    return folder


def _load(folder: Path, strict: bool, opts: CheckOptions) -> Survey:
    errors = ErrorCollector()
    doubts: list[str] = []
    findings: list[Finding] = []
    mr = opts.max_reported
    limits = {"max_reported": mr, "max_bytes": opts.max_table_bytes}

    doc = None
    entry = inspect(folder, TOML_NAME)
    if entry.state == "absent":
        errors.add(f"{TOML_NAME}: missing file (every survey folder has one)")
    elif entry.state == "problem":
        errors.add(f"{TOML_NAME}: {entry.problem}")
    else:
        assert entry.path is not None
        doc = load_toml(entry.path, TOML_NAME, errors, max_bytes=opts.max_toml_bytes)
    if doc is not None:
        config, part = parse_config(doc, errors=errors, doubts=doubts, options=opts)
    else:
        config, part = None, parse_config({}, errors=ErrorCollector())[1]
        for section in ("imu", "depth", "dvl", "gnss"):
            part[section]["kind"] = part[section]["quantity"] = None  # unknown: only existence

    def wanted(section: str, key: str = "file"):
        return part[section].get(key)

    imu = depth = dvl = gnss = None
    if wanted("imu") and wanted("imu", "kind"):
        imu = T.load_imu(folder, wanted("imu"), wanted("imu", "kind"), errors, **limits)
    elif wanted("imu"):
        resolve_file(folder, wanted("imu"), errors, max_bytes=opts.max_table_bytes)
    if wanted("depth") and wanted("depth", "quantity"):
        depth = T.load_depth(folder, wanted("depth"), wanted("depth", "quantity"), errors,
                             **limits)
    elif wanted("depth"):
        resolve_file(folder, wanted("depth"), errors, max_bytes=opts.max_table_bytes)
    if wanted("dvl"):
        dvl = T.load_dvl(folder, wanted("dvl"), errors, **limits)
    if wanted("gnss"):
        gnss = T.load_gnss(folder, wanted("gnss"), errors, **limits)
    lines = T.load_lines(folder, LINES_NAME, errors, **limits)

    ssh, reference = _load_survey_files(folder, part["survey"], errors, doubts, opts)

    calibration = None
    entry = inspect(folder, CALIBRATION_NAME)
    if entry.state == "problem":
        errors.add(f"{CALIBRATION_NAME}: {entry.problem}")
    elif entry.state == "file":
        assert entry.path is not None
        calibration = load_calibration(entry.path, errors, display=CALIBRATION_NAME,
                                       max_bytes=opts.max_toml_bytes)
    _check_calibration(wanted("imu", "kind"), imu, calibration, errors)

    # plausibility and time checks of what loaded
    absolute_imu_time = False
    for table in (imu, depth, dvl, gnss):
        if table is not None:
            doubts += (found := V.time_scale_problems(table.t, table.file, opts))
            absolute_imu_time |= table is imu and bool(found)
    if imu is not None:
        doubts += V.imu_problems(imu, calibration, opts)
    if depth is not None:
        doubts += V.depth_problems(depth, gnss, opts)
    if dvl is not None:
        doubts += V.dvl_problems(dvl, opts)
    if gnss is not None:
        doubts += V.gnss_problems(gnss, opts)
    if strict:
        for d in doubts:
            errors.add(d)
    if imu is not None and not absolute_imu_time:  # else the IMU span says nothing
        for problem in _time_problems(imu, depth, dvl, gnss, lines, ssh, part["gravity_tie"],
                                      opts):
            errors.add(problem)
    errors.raise_if_any()
    assert config is not None and imu is not None and depth is not None
    assert dvl is not None and gnss is not None

    for d in doubts:
        file, _, message = d.partition(": ")
        findings.append(Finding("warning", "plausibility", file, message))
    t0, t1 = float(imu.t[0]), float(imu.t[-1])
    for table in (depth, dvl, gnss):
        findings += V.coverage_findings(table.t, table.file, t0, t1)
    if lines is not None and len(lines):
        outside = (lines.t_end < t0) | (lines.t_start > t1)
        if outside.any():
            ids = ", ".join(lines.line_id[outside][:5])
            findings.append(Finding("warning", "coverage", lines.file,
                                    f"{int(outside.sum())} lines lie outside the IMU time span "
                                    f"({t0:.6g} .. {t1:.6g} s): {ids}"))
    for i, tie in enumerate(config.gravity_ties, start=1):
        if tie.t_start < t0 or tie.t_end > t1:
            findings.append(Finding("warning", "coverage", TOML_NAME,
                                    f"[[gravity_tie]][{i}] ({tie.t_start:g} .. {tie.t_end:g} s) "
                                    f"is not within the IMU time span ({t0:.6g} .. {t1:.6g} s)"))
    for table in (imu, depth, dvl):
        findings += V.gap_findings(table.t, table.file, opts)
    if isinstance(ssh, T.SeaSurfaceSeries):
        findings += V.sea_series_coverage(ssh, t0, t1)

    loaded = {k: v for k, v in (("sea_surface_height", ssh), ("reference_field", reference))
              if v is not None}
    if loaded:
        config = dataclasses.replace(config, survey=dataclasses.replace(config.survey, **loaded))
    return Survey(folder, config, imu, depth, dvl, gnss, lines, calibration, tuple(findings))


def _time_problems(imu: ImuTable, depth: DepthTable | None, dvl: DvlTable | None,
                   gnss: GnssTable | None, lines: LinesTable | None, ssh, ties: list[dict],
                   opts: CheckOptions) -> list[str]:
    """The tables' time stamps against the IMU's (:mod:`vgrav.surveys.time_checks`); when the
    IMU's own are unusable its span is not used to judge the others."""
    out = TC.imu_time_problems(imu, opts)
    if out:
        return out
    t0, t1 = TC.imu_span(imu)
    for table in (depth, dvl, gnss):
        if table is not None:
            out += TC.table_time_problems(table, t0, t1, opts)
    if lines is not None:
        out += TC.lines_time_problems(lines, t0, t1, opts)
    if isinstance(ssh, T.SeaSurfaceSeries):
        out += TC.series_time_problems(ssh, t0, t1)
    out += TC.tie_time_problems(ties, t0, t1, opts, source=TOML_NAME)
    out += TC.coverage_problems(imu, depth, dvl, opts)
    return out


def _load_survey_files(folder: Path, survey: dict, errors: ErrorCollector, doubts: list[str],
                       opts: CheckOptions):
    """The tables [survey] names: the sea-surface file (a surface or a series) and the v1.1
    reference field; their plausibility problems go to ``doubts``."""
    limits = {"max_reported": opts.max_reported, "max_bytes": opts.max_table_bytes}
    ssh = reference = None
    name = survey.get("sea_surface_height")
    if isinstance(name, Path):
        ssh = T.load_sea_surface(folder, name.as_posix(), errors, **limits)
        if isinstance(ssh, T.SeaSurfaceSeries):
            doubts += V.sea_series_problems(ssh, opts)
        elif ssh is not None:
            doubts += V.sea_surface_problems(ssh, opts)
    name = survey.get("reference_field")
    if isinstance(name, Path):
        reference = T.load_reference_field(folder, name.as_posix(),
                                           survey.get("reference_field_length"), errors,
                                           **limits)
        if reference is not None:
            doubts += V.reference_field_problems(reference, opts)
    return ssh, reference


def _check_calibration(kind: str | None, imu: ImuTable | None, cal: Calibration | None,
                       errors: ErrorCollector) -> None:
    """The calibration must fit the IMU: one entry per sensor (3 per block for a triad)."""
    if kind == "redundant":
        if cal is None:
            errors.add(f'{CALIBRATION_NAME}: missing file (required with [imu].kind = '
                       '"redundant": it gives the sensor axes)')
            return
        if isinstance(imu, T.ImuRedundant):
            for block, n in (("gyro", imu.gyro.shape[1]), ("accel", imu.accel.shape[1])):
                m = len(getattr(cal, block))
                if m != n:
                    errors.add(f"{CALIBRATION_NAME}: [{block}] has {m} sensors, {imu.file} has "
                               f"{n} {block}_k columns")
    elif kind in ("increments", "rates") and cal is not None:
        for block in ("gyro", "accel"):
            m = len(getattr(cal, block))
            if m != 3:
                errors.add(f"{CALIBRATION_NAME}: [{block}] has {m} sensors; a triad IMU "
                           f'([imu].kind = "{kind}") has 3')
