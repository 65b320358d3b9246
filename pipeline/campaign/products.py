"""The merged map's products: map.tif, map.nc, map.csv and summary.json in the campaign's
output folder's ``products/``, one transaction (:mod:`vgrav.pipeline.products.transaction`);
the saved contributions are beside it in ``surveys/``."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

__all__ = ["campaign_summary", "write_campaign_products"]


def campaign_summary(result, config) -> dict:
    from vgrav.pipeline.campaign.fingerprint import _plain

    lay = result.layout
    g = lay.grid
    first = result.contributions[0].meta
    return {
        "campaign": result.spec.name,
        "method": "campaign",
        "source": result.spec.source,
        "time_origin": first.get("time_origin"),
        "members": list(result.spec.members),
        "solved": result.solved,
        "reused": result.reused,
        "layout": {"crs": g.crs.to_string(), "x0": g.x0, "y0": g.y0, "spacing": g.spacing,
                   "nx": g.nx, "ny": g.ny, "origin_lonlat": list(lay.origin_lonlat),
                   "h_ref": lay.h_ref, "reference_depth_m": lay.reference_depth,
                   "h_deep": lay.h_deep, "sources": lay.layer.n, "fingerprint": lay.fingerprint(),
                   "fixed": result.spec.layout is not None},
        "field_model": {"statistics": result.merged.statistics, "level": result.level.as_dict(),
                        "covered_nodes": int(np.sum(result.covered))},
        "surveys": result.surveys,
        "back_substitution": {
            "done": result.tracks, "updated": result.updated, "kept": result.kept,
            "update_tolerance_sigma": result.spec.update_tolerance,
            "products": {n: f"../surveys/{n}/products" for n in result.spec.members}
            if result.tracks else {},
            "iterations": result.iterations},
        "settings": _plain(config),
        "timing": {"stage_seconds": result.seconds},
    }


def write_campaign_products(out: Path, result, config, *, wall: float,
                            reporter=None) -> list[str]:
    """The merged map's files and summary.json; with ``reporter``
    (:func:`vgrav.reports.campaign.build_campaign_report`, given by the command layer) also the
    campaign report (crossovers.csv, report.html) from the back-substituted surveys' products
    beside ``out`` (``out/../surveys``)."""
    from vgrav.pipeline.products.transaction import products_transaction
    from vgrav.pipeline.products.writer import write_map_files

    summary = campaign_summary(result, config)
    first = result.contributions[0].meta
    out = Path(out)
    with products_transaction(out) as tmp:
        names = write_map_files(tmp, result.map_product, summary,
                                ellipsoid=first.get("ellipsoid", result.layout.ellipsoid),
                                time_origin=first["time_origin"])
        if reporter is not None:
            t0 = time.perf_counter()
            reporter(tmp, out.parent / "surveys")
            _set_times(tmp / "summary.json", {"report": time.perf_counter() - t0,
                                              "total": time.perf_counter() - wall})
            names = [*names, "crossovers.csv", "report.html"]
        else:
            _set_times(tmp / "summary.json", {"total": time.perf_counter() - wall})
    return names


def _set_times(path: Path, seconds: dict) -> None:
    summary = json.loads(path.read_text(encoding="utf-8"))
    summary["timing"]["stage_seconds"].update(seconds)
    path.write_text(json.dumps(summary, indent=2, ensure_ascii=False, allow_nan=False) + "\n",
                    encoding="utf-8")
