"""The in-process simulation: the coordinator and every agent on one in-memory bus."""

from __future__ import annotations

import gc
from collections.abc import Callable
from pathlib import Path

from ..config.experiment import Experiment
from ..errors import DilicError
from ..results.folder import ResultsWriter, checkpoint_file, early_ends
from ..transport.bus import InMemoryBus
from .coordinator import Coordinator, TrialResult, config_run_id
from .service import AgentService, fetch_config
from .team import TeamEngine, uncompiled


ENGINES = ("auto", "team", "services")


def simulate(
    *, experiment: Experiment, out: str | Path | None = None,
    on_trial: Callable[[TrialResult, list[dict]], None] | None = None,
    bus: InMemoryBus | None = None, engine: str = "auto",
    stop_at: Callable[[int], int | None] | None = None, keep_trials: int = 1,
    trial_dtype: str = "float32", resume: ResultsWriter | None = None,
) -> list[dict]:
    """Run every iteration of ``experiment``; returns the metrics rows.

    With ``out``, writes the results folder (without plots: see
    :func:`dilic.agents.results.plots.render`). ``on_trial(result, rows)`` is called after
    each trial. ``bus`` lets a caller watch the messages (``InMemoryBus(log=[])``).
    ``engine``: ``team``, every agent in one compiled loop, or ``services``, one
    agent service each on the in-memory bus (the code of a distributed run); both
    write the same bytes. ``auto``: the team engine when it can run every arm (the
    paper's two-link arm on its own model), else the services. ``stop_at(k)``: a sample at which to stop trial k (the
    test form of ``dilic stop --at-sample``), or None. ``keep_trials`` and
    ``trial_dtype``: see :class:`ResultsWriter`. ``resume``: the writer of an interrupted run's folder
    (``ResultsWriter.resume``): the run goes on after its last recorded trial, its
    agents from their checkpoints there; the rows returned are the whole run's.
    """
    if engine not in ENGINES:
        raise DilicError(f"engine {engine!r}: give one of {', '.join(ENGINES)}")
    out = Path(out) if out is not None else (resume.out if resume is not None else None)
    if engine == "auto":
        engine = "services" if uncompiled(experiment) else "team"
    bus = bus if bus is not None else InMemoryBus()
    run = resume.run if resume is not None else config_run_id(experiment)
    # the slices first: one that refuses its configuration does so before a folder is written
    # (a resumed run goes on with the P its failed trials backed off, as a resumed coordinator does)
    coordinator = Coordinator(experiment=experiment, bus=bus, run=run,
                              failures=early_ends(resume.rows).failures if resume is not None else 0)
    if resume is not None:
        writer = resume
    else:
        writer = ResultsWriter(out, experiment, run, keep_trials=keep_trials,
                               trial_dtype=trial_dtype) if out is not None else None
    if resume is None and writer is not None:
        writer.write_models(coordinator.models())
    coordinator.serve()
    team = None
    if engine == "team":
        team = TeamEngine(coordinator=coordinator, bus=bus, checkpoints={
            a.id: checkpoint_file(out, a.id) for a in experiment.agents} if out is not None else None)
    else:
        for a in experiment.agents:
            svc = AgentService(config=fetch_config(bus, experiment.name, a.id, timeout=0.0), bus=bus,
                               checkpoint=checkpoint_file(out, a.id) if out is not None else None)
            svc.stepper.prepare()  # the arm to the first trial's start (a robot behind ROS 2 moves there)
    # The tables built at configuration live for the whole run: keep them out of
    # the garbage collector's scans.
    gc.collect()
    gc.freeze()
    rows: list[dict] = list(resume.rows) if resume is not None else []
    try:
        for k in range(resume.recorded + 1 if resume is not None else 1, experiment.iterations + 1):
            start = coordinator.start(k)
            at = stop_at(k) if stop_at is not None else None
            if at is not None:
                coordinator.stop(f"stop requested at sample {at}", at_sample=at)
            if team is not None:
                team.run_trial(start)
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

