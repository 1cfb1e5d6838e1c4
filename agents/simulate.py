"""The in-process simulation: the coordinator and every agent on one in-memory bus."""

from __future__ import annotations

import gc
from collections.abc import Callable
from pathlib import Path

from .bus import InMemoryBus
from .config import Experiment
from .coordinator import Coordinator, TrialResult, config_run_id
from .errors import DilicError
from .results import ResultsWriter, checkpoint_file
from .service import AgentService


def simulate(
    *, experiment: Experiment, out: Path | None = None,
    on_trial: Callable[[TrialResult, list[dict]], None] | None = None,
    bus: InMemoryBus | None = None,
) -> list[dict]:
    """Run every iteration of ``experiment``; returns the metrics rows.

    With ``out``, writes the results folder (without plots: see
    :func:`dilic.agents.plots.render`). ``on_trial(result, rows)`` is called after
    each trial. ``bus`` lets a caller watch the messages (``InMemoryBus(log=[])``).
    """
    bus = bus if bus is not None else InMemoryBus()
    run = config_run_id(experiment)
    writer = ResultsWriter(out, experiment, run) if out is not None else None
    coordinator = Coordinator(experiment=experiment, bus=bus, run=run)
    coordinator.serve()
    for a in experiment.agents:
        agent = AgentService(agent=a.id, experiment=experiment.name, bus=bus,
                             checkpoint=checkpoint_file(out, a.id) if out is not None else None)
        agent.fetch_config(timeout=0.0)
    # The tables built at configuration live for the whole run: keep them out of
    # the garbage collector's scans.
    gc.collect()
    gc.freeze()
    rows: list[dict] = []
    try:
        for k in range(1, experiment.iterations + 1):
            coordinator.start(k)
            bus.poll()
            if not coordinator.complete():
                raise DilicError(f"trial {k}: no report from agents {coordinator.missing()}")
            result = coordinator.result()
            trial_rows = writer.add(result) if writer is not None else result.rows(experiment.dt)
            rows.extend(trial_rows)
            if on_trial is not None:
                on_trial(result, trial_rows)
    finally:
        gc.unfreeze()
    return rows

