"""The pure core: the arm models and plants (``arms``, ``plant``), the law compiled once
(``kernels``) and its profiles and Q-filter (``law``), the impedance model, graph,
signals, trial lengths and how they end, pacing's rules, metrics and the per-agent
tables.

Pure: it reads no file, opens no socket and imports nothing of dilic above it (only
itself, ``dilic.agents.errors`` and the protocol's types).
"""
