"""The products folder of ``vgrav run``: its files and contract version (``files``), the atomic
writer (``writer``), the reader (``reader``) and the software versions recorded in summary.json
(``versions``)."""
