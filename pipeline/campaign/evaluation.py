"""A simulated campaign's merged map against the truth, and each survey alone against it.

The truth at the grid nodes is each member's ``truth/map.csv`` (docs/scenarios.md)
interpolated there: the members of a simulated campaign map one field, so where several truth
maps cover a node they agree (their largest difference is reported) and their mean is used.

For the merged map: error statistics (:func:`vgrav.pipeline.evaluation.metrics.error_stats`:
mean, rms, max, and z = rms(error / sigma)) over its covered nodes, and the same on the nodes
exactly k surveys cover (``merged_by_coverage``). For each survey: the same
over the survey's own covered nodes for the survey alone (its data with the campaign's prior,
as in summary.json's ``surveys``) and for the merged map on those nodes, and the same two over
the ``shared`` nodes (covered by this survey and at least one other).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vgrav.pipeline.campaign.merge import covered_nodes, field_map, survey_alone
from vgrav.pipeline.evaluation.metrics import error_stats
from vgrav.pipeline.evaluation.truth import read_lines, read_truth
from vgrav.surveys.errors import InputError

__all__ = ["campaign_truth", "evaluate_campaign"]

COMPONENTS = ("dg", "xi", "eta")
#: largest allowed distance between a truth map's x/y and its lon/lat in the campaign CRS (m)
CRS_TOLERANCE_M = 1.0


def campaign_truth(grid, folders: list[Path]) -> tuple[dict[str, np.ndarray], float]:
    """The truth at the grid's nodes (flat, NaN where no member's truth map reaches) and the
    largest difference between two members' truth there (mGal or arcsec)."""
    xn, yn = grid.node_xy()
    stacks = {c: [] for c in COMPONENTS}
    for folder in folders:
        tm = read_truth(Path(folder) / "truth").map
        px, py = grid.to_xy(tm.lon.ravel(), tm.lat.ravel())
        xx, yy = np.meshgrid(tm.x, tm.y)
        worst = float(np.nanmax(np.hypot(np.asarray(px) - xx.ravel(),
                                          np.asarray(py) - yy.ravel())))
        if not worst <= CRS_TOLERANCE_M:
            raise InputError(f"{folder / 'truth' / 'map.csv'}: x/y differ from lon/lat in the "
                             f"campaign CRS ({grid.crs.name}) by {worst:.3f} m; the truth map "
                             "must be in the campaign's CRS")
        at = tm.interpolate(xn, yn)
        for c in COMPONENTS:
            stacks[c].append(at[c])
    truth, spread = {}, 0.0
    for c in COMPONENTS:
        s = np.vstack(stacks[c])
        n = np.sum(np.isfinite(s), axis=0)
        if np.any(n > 1):
            spread = max(spread, float(np.nanmax(np.nanmax(s[:, n > 1], axis=0)
                                                 - np.nanmin(s[:, n > 1], axis=0))))
        with np.errstate(invalid="ignore"):
            truth[c] = np.where(n > 0, np.nansum(np.where(np.isfinite(s), s, 0.0), axis=0)
                                / np.maximum(n, 1), np.nan)
    return truth, spread


def _by_coverage(product, truth: dict, mask: np.ndarray, count: np.ndarray) -> dict:
    """The merged map's statistics on the nodes of ``mask`` that exactly k surveys cover, for
    every k present (``{"1": ..., "2": ...}``): a stationary prior's sigma is honest on
    average, not necessarily where few lines constrain the field (docs/campaign.md)."""
    return {str(k): _stats(product, truth, mask & (count == k))
            for k in range(1, int(count.max(initial=0)) + 1) if np.any(mask & (count == k))}


def _stats(product, truth: dict, mask: np.ndarray) -> dict[str, Any]:
    out: dict[str, Any] = {"n_nodes": int(mask.sum())}
    for c in COMPONENTS:
        err = getattr(product, c).ravel()[mask] - truth[c][mask]
        out[c] = error_stats(err, getattr(product, f"{c}_sigma").ravel()[mask])
    return out


def evaluate_campaign(result, config, folders: list[Path] | None = None) -> dict[str, Any]:
    """The merged map and every survey alone against the members' truth (a dict for
    evaluation.json; ``result`` from :func:`vgrav.pipeline.campaign.run.run_campaign`)."""
    folders = list(result.spec.members.values()) if folders is None else folders
    layout, product = result.layout, result.map_product
    truth, spread = campaign_truth(layout.grid, folders)
    has_truth = np.isfinite(truth["dg"])
    merged_mask = result.covered & product.constrained.ravel() & has_truth
    own = [covered_nodes(layout.grid, [c.line_xy]) for c in result.contributions]
    count = np.sum(own, axis=0)
    out: dict[str, Any] = {"truth_spread": spread,
                           "merged": _stats(product, truth, merged_mask),
                           "merged_by_coverage": _by_coverage(product, truth, merged_mask, count),
                           "surveys": {}}
    frac = config.map.constrained_fraction
    for c, mask in zip(result.contributions, own, strict=True):
        theta, cov = survey_alone(c, result.merged.prior_sigma)
        alone, _ = field_map(layout, config.field, result.merged.statistics, theta, cov, mask,
                             constrained_fraction=frac)
        use = mask & alone.constrained.ravel() & product.constrained.ravel() & has_truth
        shared = use & (count > 1)
        out["surveys"][c.name] = {
            "covered": {"alone": _stats(alone, truth, use), "merged": _stats(product, truth, use)},
            "shared": {"alone": _stats(alone, truth, shared),
                       "merged": _stats(product, truth, shared)},
        }
    return out


def _part(st: dict, comp: str) -> str:
    """``dg 0.18 mGal z 0.54`` (``xi 0.50" z 1.18``) of one component's error statistics."""
    if st["rms"] is None:
        return f"{comp} -"
    unit = " mGal" if comp == "dg" else '"'
    z = st["rms_normalized"]
    return f"{comp} {st['rms']:.2f}{unit}" + (f" z {z:.2f}" if z is not None else "")


def evaluation_lines(ev: dict[str, Any]) -> list[str]:
    """A few lines for the terminal: rms error and z of the merged map and of each survey."""
    def fmt(s: dict) -> str:
        if any(s[c]["rms"] is None for c in COMPONENTS):
            return "no nodes"
        return ", ".join(_part(s[c], c) for c in COMPONENTS) + f" ({s['n_nodes']} nodes)"

    lines = [f"merged map error: {fmt(ev['merged'])}"]
    for name, s in ev["surveys"].items():
        lines.append(f"  {name} alone {fmt(s['covered']['alone'])}")
        lines.append(f"  {name:<{len(name)}} merged there {fmt(s['covered']['merged'])}")
    return lines


def is_campaign_output(target: Path) -> Path | None:
    """The campaign's products folder if ``target`` is a ``vgrav campaign`` output folder
    (it holds ``products/summary.json`` of method ``campaign``) or that products folder."""
    import json

    target = Path(target)
    for products in (target, target / "products"):
        path = products / "summary.json"
        if path.is_file():
            try:
                method = json.loads(path.read_text(encoding="utf-8")).get("method")
            except (OSError, ValueError):
                return None
            return products if method == "campaign" else None
    return None


def evaluate_campaign_products(products_dir: Path) -> dict[str, Any]:
    """The merged map of a written campaign against its members' truth, and each member's
    back-substituted products (``../surveys/NAME/products``) against its own truth.

    The merged map is read from map.nc (NaN where not constrained); its covered nodes are
    those near any member's tack and tie keyframes (the saved contributions' ``line_xy``).
    Each member's products are evaluated as ``vgrav evaluate`` evaluates one survey
    (:func:`vgrav.pipeline.evaluation.metrics.evaluate`: map, track, sensors).
    """
    import json
    import types

    import pyproj

    from vgrav.factors.grid import MapGrid
    from vgrav.pipeline.campaign.contribution import Contribution
    from vgrav.pipeline.campaign.run import CONTRIBUTION, SURVEYS_DIR
    from vgrav.pipeline.evaluation.metrics import evaluate
    from vgrav.pipeline.products.api import open_map
    from vgrav.pipeline.products.reader import read_products

    products_dir = Path(products_dir)
    summary = json.loads((products_dir / "summary.json").read_text(encoding="utf-8"))
    lay = summary["layout"]
    grid = MapGrid(pyproj.CRS.from_user_input(lay["crs"]), float(lay["x0"]), float(lay["y0"]),
                   float(lay["spacing"]), int(lay["nx"]), int(lay["ny"]))
    ds = open_map(products_dir)
    product = types.SimpleNamespace(**{k: np.asarray(ds[k].values, float)
                                       for c in COMPONENTS for k in (c, f"{c}_sigma")})
    constrained = np.isfinite(product.dg).ravel()
    surveys_dir = products_dir.parent / SURVEYS_DIR
    folders, line_xy = {}, []
    for name, entry in summary.get("surveys", {}).items():
        folder = Path(entry.get("folder") or "")
        if not folder.is_dir():
            raise InputError(f"{products_dir / 'summary.json'}: survey {name}: folder "
                             f"{str(folder)!r} not found (evaluate from where the campaign "
                             "ran, or with the survey folders in place)")
        folders[name] = folder
        path = surveys_dir / name / CONTRIBUTION
        if path.is_file():
            line_xy.append(Contribution.load(path).line_xy)
    truth, spread = campaign_truth(grid, list(folders.values()))
    has_truth = np.isfinite(truth["dg"])
    covered = covered_nodes(grid, line_xy) if line_xy else np.ones(grid.n_nodes, bool)
    mask = covered & constrained & has_truth
    out: dict[str, Any] = {"campaign": summary.get("campaign"), "truth_spread": spread,
                           "merged": _stats(product, truth, mask), "surveys": {}}
    if line_xy:
        count = np.sum([covered_nodes(grid, [xy]) for xy in line_xy], axis=0)
        out["merged_by_coverage"] = _by_coverage(product, truth, mask, count)
    for name, folder in folders.items():
        prod = surveys_dir / name / "products"
        if not (prod / "summary.json").is_file():
            continue
        ev = evaluate(read_products(prod), read_truth(folder / "truth"),
                      lines=read_lines(prod))
        out["surveys"][name] = {"products": str(prod), "map": ev["map"], "track": ev["track"],
                                "sensors": ev["sensors"]}
    return out


def campaign_evaluation_lines(ev: dict[str, Any]) -> list[str]:
    """Terminal lines of :func:`evaluate_campaign_products`."""
    part = _part
    m = ev["merged"]
    lines = [f"merged map error ({m['n_nodes']} covered nodes): "
             + ", ".join(part(m[c], c) for c in COMPONENTS)]
    for name, s in ev["surveys"].items():
        cov = s["map"]["covered"]
        tr = s["track"]
        lines.append(f"  {name} back-substituted: map " + ", ".join(
            part(cov[c], c) for c in COMPONENTS) + "; track " + ", ".join(
            part(tr["field"][c], c) for c in COMPONENTS)
            + f"; position {tr['position']['horizontal']['rms']:.2f} m")
    return lines
