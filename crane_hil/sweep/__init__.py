"""Safety maps: many independent simulated runs over a grid of configurations and controllers.

- :mod:`~crane_hil.sweep.grid`: ``--grid KEY=V1,V2`` / ``start:stop:n`` parsed and validated into cells
- :mod:`~crane_hil.sweep.cell`: one cell, run the way ``crane-hil run --sim`` runs, into one row
- :mod:`~crane_hil.sweep.engines`: where the cells run: a warm local process pool, or Ray
- :mod:`~crane_hil.sweep.results`: ``results.csv``, appended and flushed per row; resume by cell key
- :mod:`~crane_hil.sweep.maps`: heat maps ``map_<metric>.png`` and ``summary.md``
"""
