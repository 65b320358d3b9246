"""Campaigns: several surveys of one region merged exactly into one map.

Each survey's joint graph is solved on one shared field layout
(:mod:`vgrav.pipeline.joint.layout`); its own variables are eliminated onto the field's
sources and level (:mod:`~vgrav.pipeline.campaign.contribution`); the contributions are summed
with one prior (:mod:`~vgrav.pipeline.campaign.merge`). :func:`run_campaign` runs the
per-survey work as dask tasks (:mod:`~vgrav.pipeline.campaign.tasks`) and writes the merged
products (:mod:`~vgrav.pipeline.campaign.products`); docs/campaign.md.
"""

from vgrav.pipeline.campaign.run import run_campaign
from vgrav.pipeline.campaign.spec import load_campaign

__all__ = ["load_campaign", "run_campaign"]
