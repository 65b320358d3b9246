"""Back-substitution: each survey's trajectory, sensors and products from the merged field.

After the merge, each survey's joint graph is solved again with the *other* surveys'
information on the field added as one linear factor
(:mod:`vgrav.factors.field_information`) and with the campaign's field statistics (the merged
map's prior) in place of its own fit. Its solution is then the campaign's joint solution
restricted to this survey: the field is the merged one (up to this survey's own nonlinearity)
and the trajectory, biases, scale factors and line terms are those the merged map implies, with
sigmas that include the merged map's uncertainty. The solve writes the survey's complete
products set (``OUT/surveys/NAME/products``: track.csv, sensors.csv, residuals.csv, the map,
summary.json with a ``campaign`` block), as ``vgrav run`` does.

The same solve also gives the survey's contribution at its new linearisation point (the other
surveys' factor taken out again), so a merge of these refreshed contributions is one more
Gauss-Newton step of the whole campaign; :func:`vgrav.pipeline.campaign.run.run_campaign`
repeats the two until a merge moves the field by less than the tolerance (summary.json
``back_substitution.iterations``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import time
from pathlib import Path

import numpy as np

from vgrav.factors.field_information import FieldInformation, field_information_family
from vgrav.pipeline.campaign.contribution import Contribution, contribution_from_solve

__all__ = ["UPDATED", "base_key", "campaign_run_config", "node_sigmas", "others_information",
           "staleness", "update_key", "update_survey"]

COMPONENTS = ("dg", "xi", "eta")

log = logging.getLogger(__name__)

#: the refreshed contribution beside the survey's back-substituted products
UPDATED = "updated.npz"


def campaign_run_config(config, statistics: dict):
    """The run configuration of a back-substitution: the campaign's field statistics, fixed."""
    from vgrav.pipeline.campaign.merge import campaign_config

    field = dataclasses.replace(campaign_config(config.field, statistics), fit_statistics=False)
    return dataclasses.replace(config, field=field)


def others_information(contribs, index: int) -> tuple[np.ndarray, np.ndarray]:
    """The summed information ``(H, eta)`` of every contribution but ``contribs[index]``."""
    n = contribs[index].info.shape[0]
    info, eta = np.zeros((n, n)), np.zeros(n)
    for j, c in enumerate(contribs):
        if j != index:
            info += c.info
            eta += c.eta
    return info, eta


def base_key(contrib: Contribution) -> str:
    """The survey's own key (files, configuration, layout) of a contribution, refreshed or
    not."""
    return contrib.key.split(" update ")[0]


def update_key(contrib: Contribution, info: np.ndarray, eta: np.ndarray,
               statistics: dict) -> str:
    """What a back-substitution depends on: the survey's own key, the others' information and
    the campaign statistics."""
    h = hashlib.sha256(base_key(contrib).encode())
    h.update(np.ascontiguousarray(info).tobytes())
    h.update(np.ascontiguousarray(eta).tobytes())
    h.update(repr(sorted(statistics.items())).encode())
    return f"{base_key(contrib)} update {h.hexdigest()[:16]}"


def update_survey(survey_dir: str, *, runner, contrib: Contribution, others: tuple, config,
                  statistics: dict, layout, products: str, cache_key: str,
                  path: str | None = None, report: bool = False,
                  extra_meta: dict | None = None) -> Contribution:
    """Solve one survey with the other surveys' information; write its products into
    ``products``; return its refreshed contribution (saved to ``path`` when given). This is
    the campaign's back-substitution task. ``runner`` is ``vgrav run``'s
    :func:`vgrav.pipeline.run.run_survey` (given by the command, a layer above the stages);
    ``extra_meta`` goes into the refreshed contribution's meta (the merged map's sigmas it was
    made with)."""
    from vgrav.pipeline.joint.method import JointHooks

    t0 = time.perf_counter()
    fi = FieldInformation.from_information(*others)
    if fi.dropped_negative > 1e-8:
        log.warning("campaign: %s: the other surveys' information has a negative eigenvalue "
                    "of %.1e of its largest (dropped)", contrib.name, fi.dropped_negative)
    n_src = layout.layer.n
    held = {}

    def on_solved(js) -> None:
        res = js.result
        meta = {**contrib.meta, "converged": bool(res.converged),
                "iterations": int(res.iterations), "final_cost": float(res.final_cost),
                "back_substitution": True, **(extra_meta or {})}
        held["contribution"] = contribution_from_solve(
            js, name=contrib.name, key=cache_key, line_xy=contrib.line_xy, meta=meta, minus=fi,
            log_sigma_covariance=contrib.statistics.get("log_sigma_covariance"))

    start = None
    if contrib.values:
        import gtsam

        start = gtsam.Values()
        start.deserialize(contrib.values)
    hooks = JointHooks(layout=layout, extra_families=(field_information_family(fi, n_src),),
                       on_solved=on_solved, initial_values=start,
                       log_sigma_covariance=statistics.get("log_sigma_covariance"))
    block = {"campaign": {"member": contrib.name, "back_substitution": True,
                          "field_statistics": statistics,
                          "other_information_rank": int(fi.root.shape[0])}}
    runner(Path(survey_dir), out=Path(products), config=campaign_run_config(config, statistics),
           hooks=hooks, report=report, summary_extra=block)
    updated = held["contribution"]
    updated.meta["update_seconds"] = time.perf_counter() - t0
    log.info("campaign: %s back-substituted in %.1f s", contrib.name,
             updated.meta["update_seconds"])
    if path is not None:
        updated.save(Path(path))
    return updated


def node_sigmas(product, mask: np.ndarray) -> dict[str, list[float]]:
    """The map's sigmas on the nodes ``mask`` (flat), per component."""
    m = mask.reshape(product.dg.shape)
    return {c: [float(v) for v in getattr(product, f"{c}_sigma")[m]] for c in COMPONENTS}


def staleness(saved: Contribution, now, then, mask: np.ndarray, statistics: dict) -> float:
    """How far the merged map ``now`` has moved from what a saved back-substitution was made
    with, in sigmas of ``now`` on the survey's nodes ``mask``: the largest of the change of
    the field (``then``: the map of the saved solution's field) and of the relative change of
    the sigmas and of the campaign statistics. ``inf`` when the saved one does not say."""
    old_sig = saved.meta.get("node_sigma")
    old_stats = saved.meta.get("campaign_statistics")
    if old_sig is None or old_stats is None:
        return float("inf")
    m = mask.reshape(now.dg.shape)
    worst = 0.0
    for c in COMPONENTS:
        sig = getattr(now, f"{c}_sigma")[m]
        if len(old_sig[c]) != sig.size:
            return float("inf")
        worst = max(worst, float(np.max(np.abs(getattr(now, c)[m] - getattr(then, c)[m]) / sig,
                                        initial=0.0)),
                    float(np.max(np.abs(np.asarray(old_sig[c]) / sig - 1.0), initial=0.0)))
    for k in ("source_sigma", "residual_sigma", "gradient_sigma"):
        a, b = np.atleast_1d(old_stats[k]), np.atleast_1d(statistics[k])
        if a.shape != b.shape:
            return float("inf")
        worst = max(worst, float(np.max(np.abs(a / b - 1.0))))
    return worst
