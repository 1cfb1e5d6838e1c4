"""The experiment a run is made of: its typed configuration (``experiment``), the TOML
it prints (``tomlout``) and the model files it names (``model_files``).

Read by every layer and owned by none: it may import ``dilic.agents.core`` and the
errors, nothing of transport, services, results or studies. ``dilic.agents.config``
itself is the typed experiment: ``config.load(path, overrides)``, ``config.parse``,
``config.Experiment``.
"""

from .experiment import (  # noqa: F401
    PAPER_RATES,
    AgentSpec,
    Arm,
    Bounds,
    Experiment,
    Gains,
    Impedance,
    QFilter,
    Strict,
    Term,
    apply_override,
    load,
    parse,
)
