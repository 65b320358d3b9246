"""Crossover geometry, crossover errors and levelling: where lines cross (``crossings``), the
difference of their along-track values there (``coe``) and the least-squares offset and drift
per line that minimise those differences (``levelling``). The staged method levels its lines
with them; the QA report (:mod:`vgrav.reports`) measures every method's consistency with them."""
