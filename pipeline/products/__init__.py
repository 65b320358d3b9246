"""The products folder of ``vgrav run``: its files and contract version (``files``), the writer
(``writer``: map.tif as COG, map.nc, the CSV tables, summary.json), the GeoPackage (``gpkg``),
the folder transaction (``transaction``), the reader (``reader``), the units of every column
(``units``), the software versions recorded in summary.json (``versions``) and a small API::

    from vgrav.pipeline.products import open_map, open_track
"""

from vgrav.pipeline.products.api import open_map, open_track

__all__ = ["open_map", "open_track"]
