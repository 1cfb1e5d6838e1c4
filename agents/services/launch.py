"""A team on this host, and a coordinator on a bus: what `dilic run` and `dilic
coordinator` do, as functions (the command line only parses and prints).

:func:`run_team` is `dilic run`: the coordinator in this process and one OS process
per agent (``dilic agent``), over Zenoh on loopback or Unix sockets, every process
ended when it returns or raises. :func:`coordinate` is the coordinator's part alone,
on a bus you opened (a `dilic coordinator`). Both write the results folder ``out``
as `dilic simulate` does, without figures (:func:`dilic.agents.results.plots.render`
draws them).

Ctrl-C (or SIGTERM turned into it) raises :class:`RunInterrupted`, which says how
many trials the folder holds; ``resume`` (``dilic.agents.results.ResultsWriter.resume``
of that folder) goes on after them.
"""

from __future__ import annotations

import logging
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from ..config.experiment import Experiment
from ..core.pacing import DEFAULT_HOLD
from ..errors import DilicError
from ..results.folder import ResultsWriter, checkpoint_file
from ..results.storage import atomic_write_text, state_folder
from ..transport.bus import Bus
from ..transport.ports import free_ports

log = logging.getLogger(__name__)

# Set by `dilic run` in its agents' environment: the pid of the run. An agent that
# finds it ends with that process, even one killed with SIGKILL (or by the OOM
# killer), which can end nothing itself (:func:`die_with_parent`).
PARENT_ENV = "DILIC_RUN_PID"

Say = Callable[[str], None]


class RunInterrupted(KeyboardInterrupt):
    """Ctrl-C during a run: ``recorded`` trials of ``total`` are in ``out``."""

    def __init__(self, out: Path, recorded: int, total: int) -> None:
        super().__init__(f"interrupted after {recorded} of {total} trials recorded in {out}")
        self.out, self.recorded, self.total = out, recorded, total


def coordinate(*, experiment: Experiment, bus: Bus, out: Path, join_timeout: float = 120.0,
               resume: ResultsWriter | None = None, record: Path | None = None, foxglove: int | None = None,
               rate: float | None = None, hold: int = DEFAULT_HOLD,
               on_trial: Callable | None = None, say: Say = log.info, record_profile: str = "json",
               trial_dtype: str = "float32") -> None:
    """Coordinate ``experiment``'s team over ``bus`` until its last trial; writes ``out``.

    ``record``: an MCAP file of the bus traffic (with the experiment), of the profile
    ``record_profile`` ("json" or "ros2": recording.PROFILES); ``foxglove``: a
    port to serve it live on; ``rate``: samples per second of paced trials (None:
    unpaced), ``hold`` the periods a late state is waited for; ``trial_dtype``:
    the trials' float series (ResultsWriter); ``on_trial(result,
    rows)`` after each trial; ``say`` what a user is told. Raises DilicError when the
    team cannot run (a first run that recorded nothing removes its folder) and
    :class:`RunInterrupted` on Ctrl-C."""
    from .node import CoordinatorNode

    recorder = server = None
    # subscribed before the node serves anyone: nothing of the run is missed
    if record is not None:
        from ..results.recording import Recorder

        recorder = Recorder(record, experiment.name, bus, experiment=experiment, profile=record_profile)
    try:
        if foxglove is not None:
            from ..results.live import FoxgloveServer

            server = FoxgloveServer(foxglove, experiment.name, bus, experiment=experiment)
            say(f"Foxglove: open a connection to ws://127.0.0.1:{server.port}")
        node = CoordinatorNode(experiment=experiment, bus=bus, out=out, resume=resume, rate=rate, hold=hold,
                               trial_dtype=trial_dtype)
        if node.first > experiment.iterations:
            say(f"{out} already holds all {experiment.iterations} iterations: nothing to resume")
            return
        try:
            node.run(join_timeout=join_timeout, on_trial=on_trial)
        except DilicError as err:
            if resume is None and node.writer is not None and node.writer.discard():
                raise DilicError(f"{err}\nnothing was recorded: {out} is removed, and the same --out can be used "
                                 f"again") from None
            raise
        except KeyboardInterrupt:
            raise RunInterrupted(out, node.writer.recorded if node.writer is not None else 0,
                                 experiment.iterations) from None
    finally:
        if server is not None:
            server.close()
        if recorder is not None:
            bus.poll(0.1)  # deliveries still queued (the experiment's end)
            with bus.lock:
                recorder.close()
            say(f"recorded {recorder.messages} messages to {record}")


def run_team(*, experiment: Experiment, out: Path, join_timeout: float = 60.0, resume: ResultsWriter | None = None,
             record: Path | None = None, foxglove: int | None = None, rate: float | None = None,
             hold: int = DEFAULT_HOLD, rt_priority: int | None = None, lowlatency: bool = False,
             verbose: bool = False, on_trial: Callable | None = None, say: Say = log.info,
             record_profile: str = "json", trial_dtype: str = "float32") -> None:
    """`dilic run`: the coordinator here and one ``dilic agent`` process per agent on
    this host, their sessions as :func:`local_team` opens them (``lowlatency``: Zenoh's
    low-latency transport over Unix sockets in a temporary folder); each agent keeps
    its checkpoint in ``out``. The options are :func:`coordinate`'s, and the agents'
    ``rt_priority`` and ``verbose`` logging. Every agent process is ended before it
    returns or raises."""
    from ..transport.zenoh_bus import ZenohBus, session_config  # zenoh only where a run needs it

    sockets = Path(tempfile.mkdtemp(prefix="dilic-")) if lowlatency else None  # the Unix sockets' folder
    procs: list[subprocess.Popen] = []
    try:
        endpoint, zenoh_config, agent_opts = local_team(experiment, sockets)
        say(f"experiment {experiment.name}: coordinator on {endpoint}"
            f"{' (low-latency transport)' if lowlatency else ''}, {len(experiment.agents)} agent processes -> {out}")
        conf = session_config(zenoh_config=zenoh_config, listen=[endpoint], connect=(), mode="peer",
                              lowlatency=lowlatency)
        with ZenohBus(conf) as bus, announced(experiment.name, endpoint):
            for a in experiment.agents:
                cmd = [sys.executable, "-m", "dilic.cli.main", "agent", "--id", str(a.id), "--experiment",
                       experiment.name, *agent_opts[a.id], "--join-timeout", str(join_timeout),
                       "--checkpoint", str(checkpoint_file(out, a.id))]
                if verbose:
                    cmd.append("--verbose")
                if rt_priority is not None:
                    cmd += ["--rt-priority", str(rt_priority)]
                procs.append(subprocess.Popen(cmd, stdin=subprocess.DEVNULL,
                                              env={**os.environ, PARENT_ENV: str(os.getpid())}))
            coordinate(experiment=experiment, bus=bus, out=out, join_timeout=join_timeout, resume=resume,
                       record=record, foxglove=foxglove, rate=rate, hold=hold, on_trial=on_trial, say=say,
                       record_profile=record_profile, trial_dtype=trial_dtype)
    finally:
        end_processes(procs)
        if sockets:
            shutil.rmtree(sockets, ignore_errors=True)


def local_team(exp: Experiment, sockets: Path | None = None) -> tuple[str, Path | None, dict[int, list[str]]]:
    """The sessions of a team on this host, as `dilic run` opens them: the
    coordinator's endpoint, its Zenoh config file (None: the defaults), and each
    agent's session options.

    TCP on loopback (``sockets`` None): peers; each agent connects to the
    coordinator and listens, and the agents find each other by gossip.
    The low-latency transport (``sockets``: a folder for the Unix sockets): each
    agent connects to the coordinator and to its neighbours of lower id, so that
    each link is opened from one side, and no process of the team links to the
    peers gossip tells it of. With those gossip links, the links of 16 such peers
    failed to form in 4 of 5 runs here (an agent never configured, or never heard
    by a neighbour); with these, 14 of 14 formed. Gossip itself stays on, so that
    a tool given only the coordinator's endpoint (`dilic record`) still finds the
    agents and links to them."""
    if sockets is None:
        first, *ports = free_ports(1 + len(exp.agents))
        endpoint = f"tcp/127.0.0.1:{first}"
        return endpoint, None, {a.id: ["--mode", "peer", "--connect", endpoint, "--listen",
                                       f"tcp/127.0.0.1:{port}"] for a, port in zip(exp.agents, ports)}
    config = sockets / "zenoh.json5"
    config.write_text('{ scouting: { gossip: { autoconnect: { peer: [] } } } }\n')
    endpoint = f"unixsock-stream/{sockets / 'coordinator.sock'}"
    own = {a.id: f"unixsock-stream/{sockets / f'agent-{a.id}.sock'}" for a in exp.agents}
    opts, graph = {}, exp.graph
    for a in exp.agents:
        lower = sorted(j for j, _ in graph.neighbours(a.id) if j < a.id)
        opts[a.id] = ["--mode", "peer", "--lowlatency", "--zenoh-config", str(config), "--connect", endpoint,
                      *(x for j in lower for x in ("--connect", own[j])), "--listen", own[a.id]]
    return endpoint, config, opts


def local_teams_folder() -> Path:
    """Where the teams running on this host say where they listen (the user's state folder)."""
    return state_folder() / "local-teams"


@contextmanager
def announced(experiment: str, endpoint: str | None) -> Iterator[None]:
    """While it lasts, this host's `dilic status`, `stop` and `watch` find the team of
    ``experiment`` at ``endpoint`` (None: nothing is announced): a small file, removed
    at the end (:func:`find_local_team`)."""
    import json

    if endpoint is None:
        yield
        return
    path = local_teams_folder() / f"{os.getpid()}.json"
    atomic_write_text(path, json.dumps({"experiment": experiment, "endpoint": endpoint, "pid": os.getpid(),
                                        "started": time.time()}))
    try:
        yield
    finally:
        path.unlink(missing_ok=True)


def find_local_team(experiment: str | None = None) -> dict | None:
    """The team most recently started on this host by `dilic run` or `dilic coordinator
    --listen` that is still running (of ``experiment``, if given): its experiment and
    endpoint; None if there is none. Files of processes that are gone are removed."""
    import json

    folder = local_teams_folder()
    found = []
    for path in folder.glob("*.json") if folder.is_dir() else ():
        try:
            info = json.loads(path.read_text())
            os.kill(int(info["pid"]), 0)
        except ProcessLookupError:
            path.unlink(missing_ok=True)  # its process ended without removing it (SIGKILL)
            continue
        except (OSError, ValueError, KeyError, TypeError):
            continue
        if experiment is None or info.get("experiment") == experiment:
            found.append(info)
    return max(found, key=lambda i: i.get("started", 0), default=None)


def die_with_parent() -> None:
    """In an agent that `dilic run` started (:data:`PARENT_ENV` in its environment):
    ask Linux for SIGTERM when that process ends, however it ends, and end now if
    it has already. SIGTERM is the clean stop (Ctrl-C's path). Elsewhere, and off
    Linux, nothing."""
    parent = os.environ.pop(PARENT_ENV, None)
    if not parent or not sys.platform.startswith("linux"):
        return
    import ctypes
    import signal

    PR_SET_PDEATHSIG = 1
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
        log.warning("cannot ask to end with dilic run (prctl: errno %d): kill this agent by hand if the run "
                    "is killed", ctypes.get_errno())
    elif os.getppid() != int(parent):  # the run ended before the request was made
        os.kill(os.getpid(), signal.SIGTERM)


def end_processes(procs: list[subprocess.Popen], grace: float = 5.0) -> None:
    """End every agent process: they exit on their own after the experiment; else SIGTERM, then SIGKILL."""
    deadline = time.monotonic() + grace
    for p in procs:
        try:
            p.wait(timeout=max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=2.0)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
