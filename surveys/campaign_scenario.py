"""Campaign scenarios: several simulated surveys of one field, written as a campaign folder.

A campaign scenario (``vgrav simulate demo-campaign OUT``; docs/scenarios.md "Campaign
scenarios") names a base survey scenario and its members; each member states only what
differs from the base (any scenario section: lines, imu, scenario time origin, ...) and its
seed::

    [campaign]
    name = "demo-campaign"
    description = "three surveys of the demo area"
    base = "demo"                 # a bundled scenario name, or a file relative to this one
    duration_scale = 0.6          # optional: multiplies every member's duration scale

    [base]                        # optional: overrides of the base for every member
    sea = {tides = [[0.4, 12.4206, 0.0]], ssh_file = "series"}

    [[member]]
    name = "day1"                 # the member's survey folder
    seed = 1
    lines = {tack_heading = 30.0}
    scenario = {time_origin = "2026-06-01T06:00:00Z"}

The field (``[field]``, ``[area]``) comes from the base, so every member flies over the same
buried bodies; a member's ``[area]`` or ``[field]`` would give another field and is refused.
The folder holds ``campaign.toml`` (name and members, the format of ``vgrav campaign``,
docs/campaign.md) and one survey folder per member, each with its ``truth/``.
"""

from __future__ import annotations

import copy
import re
import shutil
import tempfile
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from vgrav.surveys.errors import InputError
from vgrav.surveys.scenario import Scenario, bundled_scenarios, parse_scenario

__all__ = ["CampaignScenario", "bundled_campaigns", "is_campaign_scenario",
           "load_campaign_scenario", "shared_random_field", "simulate_campaign"]

_CAMPAIGN_KEYS = {"name", "description", "base", "duration_scale"}
_MEMBER_FIXED = {"area", "field"}
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]*$")


@dataclass(frozen=True)
class CampaignScenario:
    """A parsed campaign scenario: its members as (folder name, seed, Scenario)."""

    name: str
    description: str
    duration_scale: float
    members: tuple[tuple[str, int, Scenario], ...]
    source: str = "<campaign>"


def bundled_campaigns() -> dict[str, Path]:
    """The campaign scenarios shipped with vgrav: ``{name: path}``."""
    root = resources.files("vgrav.surveys") / "scenarios" / "campaigns"
    return {Path(str(p)).stem: Path(str(p)) for p in root.iterdir() if str(p).endswith(".toml")}


def is_campaign_scenario(spec: str | Path) -> bool:
    """Whether ``spec`` names a bundled campaign scenario or a TOML file with ``[campaign]``."""
    if str(spec) in bundled_campaigns():
        return True
    path = Path(spec)
    if path.suffix != ".toml" or not path.is_file():
        return False
    try:
        return "campaign" in tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError):
        return False


def _deep_merge(base: dict, over: dict) -> dict:
    out = copy.deepcopy(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def _base_data(base: Any, path: Path) -> dict:
    if not isinstance(base, str) or not base:
        raise InputError(f"{path}: [campaign] base = {base!r}: expected a bundled scenario name "
                         "or a scenario file")
    bundled = bundled_scenarios()
    file = bundled[base] if base in bundled else path.parent / base
    try:
        return tomllib.loads(Path(file).read_text(encoding="utf-8"))
    except OSError:
        raise InputError(f"{path}: [campaign] base = {base!r}: no such file, and not a bundled "
                         f"scenario (bundled: {', '.join(sorted(bundled))})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{file}: not valid TOML ({exc})") from None


def load_campaign_scenario(spec: str | Path) -> CampaignScenario:
    """Read and validate a campaign scenario (a bundled name or a TOML file)."""
    bundled = bundled_campaigns()
    path = bundled[str(spec)] if str(spec) in bundled else Path(spec)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"{path}: cannot read the campaign scenario "
                         f"({exc.strerror or exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    unknown = sorted(set(data) - {"campaign", "base", "member"})
    if unknown:
        raise InputError(f"{path}: unknown table(s) {', '.join(unknown)} (known: campaign, "
                         "base, member)")
    head = data.get("campaign")
    if not isinstance(head, dict):
        raise InputError(f"{path}: [campaign] missing")
    bad = sorted(set(head) - _CAMPAIGN_KEYS)
    if bad:
        raise InputError(f"{path}: [campaign] unknown key(s) {', '.join(bad)} (known: "
                         f"{', '.join(sorted(_CAMPAIGN_KEYS))})")
    name = head.get("name", path.stem)
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"{path}: [campaign] name = {name!r}: expected a non-empty string")
    scale = head.get("duration_scale", 1.0)
    if isinstance(scale, bool) or not isinstance(scale, int | float) or not scale > 0:
        raise InputError(f"{path}: [campaign] duration_scale = {scale!r}: expected a positive "
                         "number")
    base = _deep_merge(_base_data(head.get("base"), path), data.get("base", {}))
    raw = data.get("member")
    if not isinstance(raw, list) or not raw:
        raise InputError(f"{path}: [[member]]: a campaign needs at least one member")
    members, seen = [], set()
    for i, m in enumerate(raw):
        where = f"{path}: [[member]] #{i + 1}"
        mname = m.get("name")
        if not isinstance(mname, str) or not _NAME.match(mname) or mname in seen:
            raise InputError(f"{where} name = {mname!r}: expected a unique folder name "
                             "(letters, digits, '.', '_', '-')")
        seen.add(mname)
        seed = m.get("seed", i + 1)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise InputError(f"{where} seed = {seed!r}: expected a non-negative integer")
        fixed = sorted(_MEMBER_FIXED & set(m))
        if fixed:
            raise InputError(f"{where} [{', '.join(fixed)}]: the field and the area are the "
                             "campaign's (set them in [base])")
        over = {k: v for k, v in m.items() if k not in ("name", "seed")}
        merged = _deep_merge(base, over)
        merged.setdefault("scenario", {})["seed"] = seed
        merged["scenario"]["name"] = mname
        members.append((mname, seed, parse_scenario(merged, source=f"{path} member {mname}",
                                                     name=mname)))
    return CampaignScenario(name=name.strip(), description=str(head.get("description", "")),
                            duration_scale=float(scale), members=tuple(members),
                            source=str(path))


def shared_random_field(members, field_seed: int, duration_scale: float = 1.0) -> list:
    """The members with the base's ``[field.random]`` prisms drawn once for all of them.

    A survey draws its random prisms from its own seed around its own line pattern; the
    members of a campaign must fly over one field. The prisms are drawn here from the field
    stream of ``field_seed`` (:func:`vgrav.surveys.simulate.random_streams`) around the union
    of the members' planned line patterns (at ``duration_scale``), and every member gets them
    as explicit ``[[field.prism]]`` bodies (its ``[field.random] count`` set to 0). Without
    random prisms the members are returned unchanged.

    Parameters
    ----------
    members : sequence of (name, seed, Scenario)
    field_seed : int
    duration_scale : float
    """
    from vgrav.surveys.simulate import random_streams
    from vgrav.surveys.trajectory import planned_line_extent
    from vgrav.surveys.truth_field import random_prisms

    base = members[0][2]
    if not base.field.random.count:
        return list(members)
    ext = np.array([planned_line_extent(sc.scaled(duration_scale)) for _, _, sc in members])
    union = (ext[:, 0].min(), ext[:, 1].max(), ext[:, 2].min(), ext[:, 3].max())
    prisms = (*base.field.prism,
              *random_prisms(base, random_streams(field_seed)["field"], union))
    return [(name, seed, sc.replace(field={"prism": prisms, "random": {"count": 0}}))
            for name, seed, sc in members]


def campaign_toml(name: str, members: list[str], reference_depth: float) -> str:
    """The campaign.toml of a simulated campaign (docs/campaign.md)."""
    listed = ", ".join(f'"{m}"' for m in members)
    return (f"# simulated by vgrav simulate; each member folder has its truth/\n"
            f'name = "{name}"\nmembers = [{listed}]\n'
            f"reference_depth = {float(reference_depth)!r}\n")


def simulate_campaign(spec: CampaignScenario | str | Path, out_dir: str | Path, *,
                      seed: int | None = None, duration_scale: float = 1.0,
                      overwrite: bool = False,
                      progress: Callable[[str, float], None] | None = None) -> list:
    """Simulate every member of a campaign scenario into ``out_dir`` (campaign.toml and one
    survey folder per member), written beside it and moved into place when complete.

    ``seed`` N gives member i (from 0) the seed N + i instead of its own; ``duration_scale``
    multiplies the scenario's ``[campaign] duration_scale``. Returns the members'
    :class:`~vgrav.surveys.simulate.SimulationResult`.
    """
    from vgrav.surveys.simulate import simulate

    cs = spec if isinstance(spec, CampaignScenario) else load_campaign_scenario(spec)
    if seed is not None and not (isinstance(seed, int) and seed >= 0):
        raise InputError(f"seed = {seed!r}: expected a non-negative integer")
    out = Path(out_dir)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not overwrite:
        raise InputError(f"{out}: exists and is not empty (choose a new folder, or replace it "
                         "with --force)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".part", dir=out.parent))
    scale = cs.duration_scale * duration_scale
    members = shared_random_field(cs.members, cs.members[0][1] if seed is None else seed, scale)
    try:
        results = []
        for i, (name, own_seed, sc) in enumerate(members):
            stage = None if progress is None else (
                lambda st, f, name=name: progress(f"{name}: {st}", f))
            results.append(simulate(sc, tmp / name, seed=own_seed if seed is None else seed + i,
                                    duration_scale=scale,
                                    progress=stage))
        (tmp / "campaign.toml").write_text(
            campaign_toml(cs.name, [m[0] for m in cs.members], results[0].reference_depth),
            encoding="utf-8")
        if out.exists():
            shutil.rmtree(out)
        tmp.replace(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    for r, (name, _, _) in zip(results, cs.members, strict=True):
        r.path = out / name
    return results
