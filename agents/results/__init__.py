"""What a run leaves: the results folder (``folder``: its writer and reader), its
storage and checkpoints (``storage``), recordings of the bus (``recording``), the
MATLAB export (``export``), the figures (``plots``) and the live view (``live``).

It may import the core, the configuration and the transport (a recorder listens on
a bus), never the services: the coordinator writes results, results never call it.
``dilic.agents.results`` itself is the folder's reader and writer:
``results.read(dir)``, ``results.ResultsWriter``.
"""

from .folder import (  # noqa: F401
    MANIFEST_VERSION,
    MISSED_FAILING,
    AgentSummary,
    AgentTiming,
    EarlyEnds,
    Results,
    ResultsWriter,
    checkpoint_file,
    csv_text,
    early_ends,
    metrics_csv,
    read,
    summarise,
    timing,
    trial_file,
)
