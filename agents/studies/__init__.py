"""Studies over many runs: sweeps of a grid of settings and seeds (``sweep``). Above
the services (a point is a ``dilic simulate`` process); nothing in dilic.agents
imports it, only the command line does.
"""
