"""Studies over many runs: sweeps of a grid of settings and seeds (``sweep``), run
as local processes or as tasks of a Dask cluster (``cluster``, which imports Dask's
distributed only when a sweep asks for a cluster). Above the services (a point is a
``dilic simulate`` process); nothing in dilic.agents imports it, only the command
line does.
"""
