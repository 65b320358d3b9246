"""campaign.toml: the campaign's name, its member surveys and, optionally, a fixed layout.

::

    name = "black-sea-2026"
    members = ["survey-a", "survey-b"]      # survey folders, relative to the campaign folder
    reference_depth = 30.0                  # optional (m); default: the first member's setting
    update_tolerance = 0.1                  # optional: keep a survey's back-substitution while
                                            # the merged map moved by less than this many of
                                            # its sigmas on the survey's nodes (0: always redo)
    merge_tolerance = 0.25                  # optional: back-substitute and merge again until a
    max_merge_rounds = 3                    # merge moves no field parameter by more than this
                                            # many of its sigmas, at most this many rounds

    [layout]                                # optional: fixes the grid and the source layers
    crs = "EPSG:32637"
    bounds = [x_min, y_min, x_max, y_max]   # m, in that CRS
    spacing = 100.0                         # m
    reference_depth = 30.0                  # m
    max_depth = 60.0                        # m: the deepest data any survey will have
    sea_surface_height = 0.0                # m above the ellipsoid
    ellipsoid = "PZ-90.11"

Without ``[layout]`` the layout is placed over the union of the members' lines: adding a survey
that widens it moves the layout, and every member is solved again. With ``[layout]`` the
surveys already solved keep their contributions.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vgrav.surveys.errors import ErrorCollector, InputError
from vgrav.surveys.toml_file import load_toml

__all__ = ["CampaignSpec", "LayoutSpec", "load_campaign"]

CAMPAIGN_TOML = "campaign.toml"
_TOP_KEYS = {"name", "members", "reference_depth", "layout", "update_tolerance",
             "merge_tolerance", "max_merge_rounds"}
#: default of campaign.toml ``update_tolerance`` (sigmas of the merged map)
UPDATE_TOLERANCE = 0.1
#: defaults of ``merge_tolerance`` (sigmas of a field parameter) and ``max_merge_rounds``
MERGE_TOLERANCE = 0.25
MAX_MERGE_ROUNDS = 3
_LAYOUT_KEYS = {"crs", "bounds", "spacing", "reference_depth", "max_depth",
                "sea_surface_height", "ellipsoid"}


@dataclass(frozen=True)
class LayoutSpec:
    crs: str | int
    bounds: tuple[float, float, float, float]
    spacing: float
    reference_depth: float
    max_depth: float
    sea_surface_height: float
    ellipsoid: str = "PZ-90.11"


@dataclass(frozen=True)
class CampaignSpec:
    """A campaign: name, member folders (name -> path) and layout settings."""

    name: str
    members: dict[str, Path]
    reference_depth: float | None = None
    layout: LayoutSpec | None = None
    source: str = ""
    update_tolerance: float = UPDATE_TOLERANCE
    merge_tolerance: float = MERGE_TOLERANCE
    max_merge_rounds: int = MAX_MERGE_ROUNDS


def _number(value, where: str, *, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{where} = {value!r}: expected a number")
    if positive and not value > 0:
        raise InputError(f"{where} = {value!r}: expected a positive number")
    return float(value)


def _member_names(paths: list[Path]) -> dict[str, Path]:
    names: dict[str, Path] = {}
    for p in paths:
        name = p.name or p.resolve().name
        base, i = name, 2
        while name in names:
            name, i = f"{base}-{i}", i + 1
        names[name] = p
    return names


def _layout(table, src: str) -> LayoutSpec:
    if not isinstance(table, dict):
        raise InputError(f"{src}: [layout] must be a table")
    unknown = sorted(set(table) - _LAYOUT_KEYS)
    if unknown:
        raise InputError(f"{src}: [layout] unknown key(s) {', '.join(unknown)} (known: "
                         f"{', '.join(sorted(_LAYOUT_KEYS))})")
    missing = sorted(_LAYOUT_KEYS - {"ellipsoid"} - set(table))
    if missing:
        raise InputError(f"{src}: [layout] missing key(s) {', '.join(missing)}")
    bounds = table["bounds"]
    if not isinstance(bounds, list) or len(bounds) != 4:
        raise InputError(f"{src}: [layout] bounds = {bounds!r}: expected [x_min, y_min, x_max, "
                         "y_max]")
    b = tuple(_number(v, f"{src}: [layout] bounds") for v in bounds)
    if not (b[2] > b[0] and b[3] > b[1]):
        raise InputError(f"{src}: [layout] bounds = {bounds!r}: x_max and y_max must exceed "
                         "x_min and y_min")
    crs = table["crs"]
    if isinstance(crs, bool) or not isinstance(crs, str | int):
        raise InputError(f"{src}: [layout] crs = {crs!r}: expected an EPSG code")
    depth = _number(table["reference_depth"], f"{src}: [layout] reference_depth")
    max_depth = _number(table["max_depth"], f"{src}: [layout] max_depth")
    if max_depth < depth:
        raise InputError(f"{src}: [layout] max_depth = {max_depth!r} is above reference_depth "
                         f"= {depth!r}")
    ellipsoid = table.get("ellipsoid", "PZ-90.11")
    from vgrav.factors.earth.ellipsoids import ELLIPSOIDS

    if ellipsoid not in ELLIPSOIDS:
        raise InputError(f"{src}: [layout] ellipsoid = {ellipsoid!r}: expected one of "
                         f"{', '.join(ELLIPSOIDS)}")
    return LayoutSpec(crs=crs, bounds=b,
                      spacing=_number(table["spacing"], f"{src}: [layout] spacing",
                                      positive=True),
                      reference_depth=depth, max_depth=max_depth,
                      sea_surface_height=_number(table["sea_surface_height"],
                                                 f"{src}: [layout] sea_surface_height"),
                      ellipsoid=ellipsoid)


def load_campaign(paths: list[Path]) -> CampaignSpec:
    """The campaign of ``paths``: one folder with a campaign.toml, or several survey folders.

    Raises
    ------
    InputError
        A missing or malformed campaign.toml (file, key and value named), a member that is not
        a survey folder.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError("campaign: give a folder with a campaign.toml, or survey folders")
    if len(paths) == 1 and (paths[0] / CAMPAIGN_TOML).is_file():
        return _from_toml(paths[0] / CAMPAIGN_TOML)
    for p in paths:
        if not p.is_dir():
            raise InputError(f"campaign: {p}: no such folder")
        if not (p / "survey.toml").is_file():
            raise InputError(f"campaign: {p}: neither a campaign folder (no {CAMPAIGN_TOML}) "
                             "nor a survey folder (no survey.toml)")
    members = _member_names(paths)
    return CampaignSpec(name="campaign", members=members, source="command line")


def _from_toml(path: Path) -> CampaignSpec:
    src = str(path)
    # the survey folder's reader of TOML: a regular file only, bounded, every problem named
    errors = ErrorCollector()
    data = load_toml(path, src, errors)
    errors.raise_if_any()
    unknown = sorted(set(data) - _TOP_KEYS)
    if unknown:
        raise InputError(f"{src}: unknown key(s) {', '.join(unknown)} (known: "
                         f"{', '.join(sorted(_TOP_KEYS))})")
    name = data.get("name")
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"{src}: name = {name!r}: expected a non-empty string")
    raw = data.get("members")
    if not isinstance(raw, list) or not raw or not all(isinstance(m, str) for m in raw):
        raise InputError(f"{src}: members = {raw!r}: expected a non-empty list of survey "
                         "folder paths (relative to the campaign folder)")
    folders = [path.parent / m for m in raw]
    for m, folder in zip(raw, folders, strict=True):
        if not (folder / "survey.toml").is_file():
            raise InputError(f"{src}: members: {m!r}: not a survey folder ({folder} has no "
                             "survey.toml)")
    ref = data.get("reference_depth")
    ref_depth = None if ref is None else _number(ref, f"{src}: reference_depth")
    layout = _layout(data["layout"], src) if "layout" in data else None
    tol = data.get("update_tolerance", UPDATE_TOLERANCE)
    tol = _number(tol, f"{src}: update_tolerance")
    if tol < 0:
        raise InputError(f"{src}: update_tolerance = {tol!r}: expected a number >= 0")
    mtol = _number(data.get("merge_tolerance", MERGE_TOLERANCE), f"{src}: merge_tolerance")
    if mtol < 0:
        raise InputError(f"{src}: merge_tolerance = {mtol!r}: expected a number >= 0")
    rounds = data.get("max_merge_rounds", MAX_MERGE_ROUNDS)
    if isinstance(rounds, bool) or not isinstance(rounds, int) or not 1 <= rounds <= 20:
        raise InputError(f"{src}: max_merge_rounds = {rounds!r}: expected a whole number "
                         "from 1 to 20")
    return CampaignSpec(name=name.strip(), members=_member_names(folders),
                        reference_depth=ref_depth, layout=layout, source=src,
                        update_tolerance=tol, merge_tolerance=mtol,
                        max_merge_rounds=rounds)
