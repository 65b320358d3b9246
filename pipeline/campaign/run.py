"""A campaign from its member surveys to the merged products.

1. the layout: fixed by campaign.toml ``[layout]``, else over the union of the members'
   lines (one preprocessing task per survey gives its extent);
2. each member's contribution (:mod:`~vgrav.pipeline.campaign.contribution`) as a dask task,
   unless ``OUT/surveys/NAME/contribution.npz`` holds one for the same survey files,
   configuration and layout;
3. the merge (:mod:`~vgrav.pipeline.campaign.merge`) and the merged map;
4. the products (map.tif, map.nc, map.csv, summary.json with each survey's figures) in
   OUT/products, written as one transaction through :mod:`vgrav.pipeline.products`.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from vgrav.factors.earth.ellipsoids import ELLIPSOIDS
from vgrav.pipeline.campaign.contribution import Contribution, survey_contribution
from vgrav.pipeline.campaign.fingerprint import config_hash, contribution_key, folder_hash
from vgrav.pipeline.campaign.merge import covered_nodes, field_map, merge, survey_alone
from vgrav.pipeline.campaign.spec import CampaignSpec
from vgrav.pipeline.campaign.tasks import dask_client, extent_task, member_results
from vgrav.pipeline.joint.layout import FieldLayout, fixed_layout, shared_layout
from vgrav.surveys.errors import InputError

__all__ = ["CampaignResult", "campaign_layout", "run_campaign"]

log = logging.getLogger(__name__)

SURVEYS_DIR = "surveys"
PRODUCTS_DIR = "products"
CONTRIBUTION = "contribution.npz"


class CampaignResult:
    """What :func:`run_campaign` did: the layout, the contributions, the merged field, the map
    and which surveys were solved (``solved``) or taken from their saved contribution
    (``reused``)."""

    def __init__(self, **kw):
        self.__dict__.update(kw)


def campaign_layout(spec: CampaignSpec, config, client) -> FieldLayout:
    """The campaign's shared field layout (fixed, or over the union of the members)."""
    if spec.layout is not None:
        lay = spec.layout
        return fixed_layout(config.field, crs=lay.crs, bounds=lay.bounds, spacing=lay.spacing,
                            reference_depth=lay.reference_depth, max_depth=lay.max_depth,
                            sea_surface_height=lay.sea_surface_height,
                            ellipsoid=ELLIPSOIDS[lay.ellipsoid])
    futures = {name: client.submit(extent_task, str(p), config=config, pure=False)
               for name, p in spec.members.items()}
    extents = list(member_results(futures, "layout: load and preprocess", spec.members).values())
    names = {e.ellipsoid for e in extents}
    if len(names) > 1:
        raise InputError(f"{spec.source}: the members use different ellipsoids "
                         f"({', '.join(sorted(names))}); one campaign needs one")
    return shared_layout(extents, config.field, margin=config.map.margin,
                         ellipsoid=ELLIPSOIDS[extents[0].ellipsoid],
                         reference_depth=spec.reference_depth)


def _saved(path: Path, key: str | None = None) -> Contribution | None:
    """The contribution saved at ``path`` (with ``key``: only if it was made for that key);
    None if there is none or it cannot be read (then it is made again)."""
    if not path.is_file():
        return None
    try:
        c = Contribution.load(path)
    except (OSError, ValueError, KeyError) as exc:
        log.warning("campaign: %s unreadable (%s); making it again", path, exc)
        return None
    return c if key is None or c.key == key else None


def run_campaign(spec: CampaignSpec, out: Path, *, config_path: Path | None = None,
                 scheduler: str | None = None, write: bool = True,
                 runner=None, reporter=None) -> CampaignResult:
    """Solve the campaign and (``write``) write its products into ``out``.

    With ``runner`` (``vgrav run``'s :func:`vgrav.pipeline.run.run_survey`), every survey is
    back-substituted (:mod:`~vgrav.pipeline.campaign.backsub`: its products in
    ``out/surveys/NAME/products``) and the refreshed contributions are merged once more; with
    ``reporter`` too (:func:`vgrav.reports.campaign.build_campaign_report`), the campaign
    report is written with the products. Both come from the command layer
    (:mod:`vgrav.pipeline.campaign_command`), which sits above the stages and the reports."""
    tracks = runner is not None
    from vgrav.pipeline.config import load_run_config
    from vgrav.pipeline.products.transaction import check_writable

    wall = time.perf_counter()
    config = load_run_config(config_path)
    out = Path(out)
    if write:
        check_writable(out / PRODUCTS_DIR)
    cfg_hash = config_hash(config)
    with dask_client(scheduler, len(spec.members)) as client:
        t0 = time.perf_counter()
        layout = campaign_layout(spec, config, client)
        t_layout = time.perf_counter() - t0
        fp = layout.fingerprint()
        log.info("campaign %s: %d members, grid %d x %d at %.0f m, %d sources, layout %s",
                 spec.name, len(spec.members), layout.grid.nx, layout.grid.ny,
                 layout.grid.spacing, layout.layer.n, fp)
        contribs: dict[str, Contribution] = {}
        futures, reused = {}, []
        for name, folder in spec.members.items():
            key = contribution_key(folder_hash(folder), cfg_hash, fp)
            path = out / SURVEYS_DIR / name / CONTRIBUTION
            saved = _saved(path, key)
            if saved is not None:
                contribs[name] = saved
                reused.append(name)
                continue
            futures[name] = client.submit(survey_contribution, str(Path(folder).resolve()),
                                          name=name,
                                          cache_key=key,
                                          config=config, layout=layout, path=str(path),
                                          pure=False, key=f"contribution-{name}-{key[-16:]}")
        t1 = time.perf_counter()
        contribs.update(member_results(futures, "solve", spec.members))
        t_solve = time.perf_counter() - t1
        ordered = [contribs[n] for n in spec.members]
        t2 = time.perf_counter()
        merged = merge(ordered, layout, config.field)
        t_merge = time.perf_counter() - t2
        updated, iterations, t_update = [], [{"merge": 1, "max_change_sigma": None}], 0.0
        solved_now: set[str] = set()
        while tracks:
            # back-substitute every member at the current merged field, merge the refreshed
            # contributions: one Gauss-Newton step of the whole campaign per round
            t3 = time.perf_counter()
            updated = _back_substitute(client, spec, out, ordered, merged, layout, config,
                                       write=write, runner=runner)
            t_update += time.perf_counter() - t3
            solved_now |= {n for (_, done, _), n in zip(updated, spec.members, strict=True)
                           if done}
            refreshed = [u for u, _, _ in updated]
            t4 = time.perf_counter()
            step = merge(refreshed, layout, config.field)
            t_merge += time.perf_counter() - t4
            iterations.append(_iteration_record(merged, step, layout, refreshed,
                                                len(iterations) + 1))
            moved = iterations[-1]["max_change_sigma"]
            log.info("campaign: merge %d from the back-substituted surveys: largest change "
                     "of a field parameter %.3f of its sigma (tolerance %.3f)",
                     len(iterations), moved, spec.merge_tolerance)
            ordered, merged = refreshed, step
            if moved < spec.merge_tolerance or len(iterations) > spec.max_merge_rounds:
                break
    t2 = time.perf_counter()
    covered = covered_nodes(layout.grid, [c.line_xy for c in ordered])
    frac = config.map.constrained_fraction
    product, level = field_map(layout, config.field, merged.statistics, merged.theta,
                               merged.cov, covered, constrained_fraction=frac)
    surveys = _per_survey(ordered, layout, config, merged, product, frac)
    t_merge += time.perf_counter() - t2
    seconds = {"layout": t_layout, "surveys": t_solve, "merge": t_merge}
    if tracks:
        seconds["back_substitution"] = t_update
    result = CampaignResult(spec=spec, layout=layout, contributions=ordered, merged=merged,
                            map_product=product, level=level, covered=covered,
                            solved=list(futures), reused=reused, surveys=surveys,
                            updated=[n for n in spec.members if n in solved_now],
                            kept={n: moved for (_, done, moved), n in zip(
                                updated, spec.members, strict=False)
                                if not done and n not in solved_now},
                            iterations=iterations if tracks else [], tracks=tracks,
                            seconds=seconds)
    if write:
        from vgrav.pipeline.campaign.products import write_campaign_products

        write_campaign_products(out / PRODUCTS_DIR, result, config, wall=wall,
                                reporter=reporter if tracks else None)
    return result


def _back_substitute(client, spec: CampaignSpec, out: Path, contribs, merged, layout, config,
                     *, write: bool, runner) -> list[tuple[Contribution, bool, float | None]]:
    """Every survey's back-substitution as dask tasks; (refreshed contribution, solved now,
    staleness of the kept one) per member.

    A saved back-substitution (``updated.npz`` beside the survey's products) is kept when its
    key still holds (nothing changed), or when the merged map has moved by less than
    ``spec.update_tolerance`` of its sigmas on the survey's nodes since it was made
    (:func:`~vgrav.pipeline.campaign.backsub.staleness`): a survey added far away, or one
    that adds little there, does not make every other survey solve again.
    """
    from vgrav.pipeline.campaign.backsub import (
        UPDATED,
        base_key,
        node_sigmas,
        others_information,
        staleness,
        update_key,
        update_survey,
    )

    frac = config.map.constrained_fraction
    results: list = [None] * len(contribs)
    futures = {}
    for i, (name, folder) in enumerate(spec.members.items()):
        c = contribs[i]
        others = others_information(contribs, i)
        key = update_key(c, *others, merged.statistics)
        path = out / SURVEYS_DIR / name / UPDATED
        products = out / SURVEYS_DIR / name / PRODUCTS_DIR
        mask = covered_nodes(layout.grid, [c.line_xy])
        now, _ = field_map(layout, config.field, merged.statistics, merged.theta, merged.cov,
                           mask, constrained_fraction=frac)
        saved = _saved(path) if (products / "summary.json").is_file() else None
        if saved is not None and base_key(saved) == base_key(c):
            if saved.key == key:
                results[i] = (saved, False, 0.0)
                continue
            then, _ = field_map(layout, config.field, merged.statistics, saved.theta,
                                merged.cov, mask, constrained_fraction=frac)
            moved = staleness(saved, now, then, mask, merged.statistics)
            if moved < spec.update_tolerance:
                log.info("campaign: %s: the merged map moved by %.3f sigma on its nodes since "
                         "its back-substitution (tolerance %.3f): kept", name, moved,
                         spec.update_tolerance)
                results[i] = (saved, False, moved)
                continue
            log.info("campaign: %s: the merged map moved by %.3f sigma on its nodes "
                     "(tolerance %.3f): back-substituting again", name, moved,
                     spec.update_tolerance)
        meta = {"node_sigma": node_sigmas(now, mask),
                "campaign_statistics": merged.statistics}
        # the dense information matrices go to the workers as data, not inside the task graph
        c_f, others_f = client.scatter([c, others], hash=False)
        futures[i] = client.submit(update_survey, str(Path(folder).resolve()), runner=runner,
                                   contrib=c_f,
                                   others=others_f, config=config,
                                   statistics=merged.statistics, layout=layout,
                                   products=str(products), cache_key=key,
                                   path=str(path) if write else None, extra_meta=meta,
                                   pure=False, key=f"update-{name}-{key[-16:]}")
    names = list(spec.members)
    done = member_results({names[i]: fut for i, fut in futures.items()}, "back-substitution",
                          spec.members)
    for i in futures:
        results[i] = (done[names[i]], True, None)
    return results


def _iteration_record(before, after, layout, contribs, number: int) -> dict:
    """How far merge ``number`` moved the field from the one before: the largest change of a
    parameter in its own sigma, and the level parameters' change in mGal."""
    d = after.theta - before.theta
    sig = np.sqrt(np.clip(np.diag(after.cov), 1e-300, None))
    n_src = layout.layer.n
    return {"merge": number, "max_change_sigma": float(np.max(np.abs(d) / sig)),
            "level_change_mgal": [float(v) for v in d[n_src:n_src + 3]],
            "max_schur_gradient_norm": float(max(np.linalg.norm(c.gradient)
                                                 for c in contribs))}


def _per_survey(contribs, layout, config, merged, product, frac) -> dict:
    """Each survey alone (its data with the campaign prior) against the merged map."""
    out = {}
    n_src = layout.layer.n
    for c in contribs:
        theta, cov = survey_alone(c, merged.prior_sigma)
        cov_nodes = covered_nodes(layout.grid, [c.line_xy])
        alone, lvl = field_map(layout, config.field, merged.statistics, theta, cov, cov_nodes,
                               constrained_fraction=frac)
        entry = {"folder": c.meta.get("folder"), "survey": c.meta.get("survey"),
                 "converged": c.meta.get("converged"), "iterations": c.meta.get("iterations"),
                 "n_keyframes": c.meta.get("n_keyframes"),
                 "solve_s": c.meta.get("solve_seconds"), "covered_nodes": int(cov_nodes.sum()),
                 "schur_gradient_norm": float(np.linalg.norm(c.gradient)),
                 "field_statistics": c.statistics, "level": lvl.as_dict()}
        if cov_nodes.any():
            m = cov_nodes.reshape(product.dg.shape)
            rel = {}
            for comp in ("dg", "xi", "eta"):
                diff = getattr(alone, comp)[m] - getattr(product, comp)[m]
                ratio = getattr(product, f"{comp}_sigma")[m] / getattr(alone, f"{comp}_sigma")[m]
                rel[comp] = {"mean_minus_campaign": float(np.mean(diff)),
                             "rms_minus_campaign": float(np.sqrt(np.mean(diff**2))),
                             "sigma_ratio_median": float(np.median(ratio))}
            entry["relative_to_campaign"] = rel
        entry["level_parameters_mgal"] = [float(v) for v in theta[n_src:n_src + 3]]
        out[c.name] = entry
    return out
