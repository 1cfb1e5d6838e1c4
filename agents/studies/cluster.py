"""A sweep on a Dask cluster (``dilic sweep --scheduler tcp://HOST:PORT``): each point
is a task on a Dask worker that runs ``dilic simulate`` for it, as a process of the
worker's machine, the very command of a local sweep (sweep._command).

Dask's distributed scheduler (an optional extra, ``dilic[cluster]``; imported only
here, and only when a sweep asks for a cluster) places the tasks, runs a lost
worker's task again on another (up to ``distributed.scheduler.allowed-failures``
times) and shows them on its dashboard. What is ours:

- where a point's results go. By default the worker streams them back: the task
  returns the point's folder as a tar archive, which the client unpacks beside the
  sweep folder and renames into place, so workers need no shared filesystem. With
  ``shared=True`` the sweep folder is at the same path on every worker (NFS, a
  cluster's home), and the worker writes the point there directly, beside its
  final place; the client renames it. Either way a point's folder appears whole,
  with its sweep-status.json, by one rename made by the client, once per point:
  an attempt of a lost worker, or of a task the client no longer wants, never does.
- that no point runs on unwatched: ``dilic simulate`` runs under a guard process
  (GUARD) that ends it, and removes its scratch folder, once the worker that started
  it is gone (its stdin, a pipe from the worker, closes) or the task was cancelled
  (the client was interrupted or went away).
- the outcomes, status files, resume and progress, which are the local sweep's
  (sweep.open_sweep, sweep.record, sweep.trials_progress): a point fails, is
  failing or is killed as it would be locally, and ``--resume`` runs only the
  points not done.

Every wait has a deadline: connecting (``connect_timeout``), a scheduler without
workers (``wait_workers``, before and during the sweep), a scheduler that no longer
answers (the same).
"""

from __future__ import annotations

import hashlib
import io
import logging
import math
import os
import shutil
import socket
import subprocess
import sys
import tarfile
import tempfile
import time
import uuid
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

from ..errors import DilicError
from . import sweep

CONNECT_TIMEOUT = 5.0  # s to reach the scheduler
WAIT_WORKERS = 60.0  # s a scheduler may have no worker, before the sweep and during it
FETCH_TIMEOUT = 600.0  # s to fetch a finished point's results (its folder, streamed back) from its worker
POLL = 0.5  # s between a task's looks at its point (finished? still wanted?) and its trial count
INCOMING = ".incoming-"  # prefix of a point's folder on its way into the sweep folder


class ClusterError(DilicError, RuntimeError):
    """The cluster cannot run the sweep (scheduler unreachable, no worker); the message says what to do."""


def _distributed():
    """Dask's distributed package, or an error naming the extra to install."""
    try:
        import distributed
    except ImportError:
        raise ClusterError("--scheduler needs Dask's distributed scheduler, not installed here: "
                           "pip install 'dilic[cluster]'") from None
    return distributed


def quiet_dask_logs() -> None:
    """Silence the log lines of Dask's client in this process (a lost connection is logged
    with its traceback): the sweep says what went wrong, and what to do, in one line."""
    _distributed()
    for name in ("distributed", "distributed.client"):
        logging.getLogger(name).setLevel(logging.CRITICAL)


# On the worker: one point.

# Runs ``dilic simulate`` (argv[2:]) and exits as it does (by the same signal if it was
# killed); once its stdin closes (the worker process that started it is gone, or the
# task closed it: cancelled) it ends the point, removes the scratch folder argv[1] and
# exits 1. A point thus never outlives its worker, nor writes on when nobody waits for it.
GUARD = """\
import os, shutil, signal, subprocess, sys, threading
scratch, cmd = sys.argv[1], sys.argv[2:]
child = subprocess.Popen(cmd, stdin=subprocess.DEVNULL)
ending = threading.Event()
def orphaned():
    while os.read(0, 4096):
        pass
    ending.set()
    child.terminate()
    try:
        child.wait(5)
    except subprocess.TimeoutExpired:
        child.kill()
        child.wait()
    shutil.rmtree(scratch, ignore_errors=True)
    os._exit(1)
threading.Thread(target=orphaned, daemon=True).start()
code = child.wait()
if ending.is_set():
    threading.Event().wait()  # the point was ended here: orphaned() cleans up and exits
if code < 0:
    signal.signal(-code, signal.SIG_DFL)
    os.kill(os.getpid(), -code)
os._exit(code)
"""


def _sha256(path: str) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _wanted(worker: Any, key: Any) -> bool:
    """Whether the scheduler still wants this task of ``worker`` (not cancelled, e.g. the
    client was interrupted or went away). Asked of the worker's own state: Dask cannot
    stop a task's thread, so the task asks, and ends its point itself."""
    try:
        ts = worker.state.tasks.get(key)
        return ts is not None and ts.state != "cancelled"
    except Exception:  # the worker's state moved in another release of distributed: run to the end
        return True


def _pack(folder: Path) -> bytes:
    """The folder's files as a tar archive, uncompressed (the trial files are zstd'd already)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        if folder.is_dir():
            for path in sorted(folder.rglob("*")):
                tar.add(path, arcname=str(path.relative_to(folder)), recursive=False)
    return buf.getvalue()


def run_point(name: str, config: str | None, overrides: list[str], keep_trials: int, config_sha: str | None,
              topic: str, shared_out: str | None) -> dict:
    """A Dask task: run point ``name`` with ``dilic simulate`` on this worker (under
    GUARD), reporting its trials done on event ``topic``; returns its exit status, log
    and seconds, with its folder as a tar archive (``tar``) or, when ``shared_out`` is
    the sweep folder (at the same path here), written under it (``staged``: a folder
    holding the point's folder, ``point``). ``error``: it could not run here."""
    from distributed import get_worker
    from distributed.worker import thread_state

    worker, key = get_worker(), thread_state.key
    where = f"worker {worker.address} ({socket.gethostname()})"
    if config is not None:
        if not Path(config).is_file():
            return {"error": f"{config}: no such file on {where}; every worker needs the experiment files "
                             f"at the same path as the client (a shared folder, or a copy: docs/cluster.md)"}
        if _sha256(config) != config_sha:
            return {"error": f"{config} on {where} is not the client's file (another sha256); "
                             f"give every worker the same copy"}
    if shared_out is not None:
        if not (Path(shared_out) / "sweep.json").is_file():
            return {"error": f"the sweep folder {shared_out} is not on {where}: --shared needs it at the same path "
                             f"on every worker (a shared filesystem); without --shared the results are streamed back"}
        scratch = Path(tempfile.mkdtemp(prefix=f"{INCOMING}{name}-", dir=shared_out))
    else:
        scratch = Path(tempfile.mkdtemp(prefix="dilic-point-", dir=worker.local_directory))
    folder = scratch / "point"
    p = sweep.Point(name=name, config=config, overrides=tuple(overrides))
    t0 = time.monotonic()
    staged = False
    try:
        with open(scratch / "log", "wb") as log:
            proc = subprocess.Popen([sys.executable, "-c", GUARD, str(scratch), *sweep._command(p, folder, keep_trials)],
                                    stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT,
                                    env={**os.environ, "COLUMNS": "200"})
        try:
            code = _watch(proc, folder, lambda n: worker.log_event(topic, {"point": name, "trials": n}),
                          lambda: _wanted(worker, key))
        finally:
            proc.stdin.close()  # the guard ends a point still running (cancelled, or an error here)
            proc.wait()
        if code is None:
            return {"error": "cancelled"}
        result = {"code": code, "seconds": time.monotonic() - t0, "log": (scratch / "log").read_bytes(),
                  "where": where}
        if shared_out is not None:
            (scratch / "log").unlink()
            staged = True
            return {**result, "staged": str(scratch)}
        return {**result, "tar": _pack(folder)}
    finally:
        if not staged:
            shutil.rmtree(scratch, ignore_errors=True)


def _watch(proc: subprocess.Popen, folder: Path, report: Callable[[int], None],
           wanted: Callable[[], bool]) -> int | None:
    """Wait for the point's process; its exit status, or None once it is no longer
    ``wanted``. Its trials done are ``report``-ed as they change (every POLL s at most)."""
    seen = -1
    while True:
        try:
            return proc.wait(timeout=POLL)
        except subprocess.TimeoutExpired:
            pass
        if not wanted():
            return None
        n = sweep._trials_done(folder)
        if n != seen:
            report(n)
            seen = n


# On the client: the sweep.


class _Lonely:
    """Whether the scheduler has had no worker (or not answered) for longer than
    ``limit`` s, asking it at most once a second."""

    def __init__(self, limit: float) -> None:
        self.limit = limit
        self.asked = -math.inf
        self.since: float | None = None

    def too_long(self, has_workers: Callable[[], bool]) -> bool:
        now = time.monotonic()
        if now - self.asked >= 1.0:
            self.asked = now
            self.since = None if has_workers() else (self.since or now)
        return self.since is not None and now - self.since > self.limit


class Cluster:
    """A client of a Dask scheduler with at least one worker (``connect``)."""

    def __init__(self, client: Any, address: str, wait_workers: float) -> None:
        self.client = client
        self.address = address
        self.wait_workers = wait_workers

    @property
    def dashboard(self) -> str:
        return self.client.dashboard_link

    def workers(self) -> dict[str, int]:
        """The scheduler's workers and their threads (the points each runs at once)."""
        return self.client.nthreads(callback_timeout=CONNECT_TIMEOUT)

    def close(self) -> None:
        try:
            self.client.close(timeout=CONNECT_TIMEOUT)
        except Exception:  # a scheduler already gone: nothing to close
            pass

    def __enter__(self) -> Cluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def run_sweep(self, *, points: list[sweep.Point], out: Path, keep_trials: int = 0, shared: bool = False,
                  on_progress: Callable[[int, int, list[sweep.Outcome]], None] | None = None) -> list[sweep.Outcome]:
        """Run every point not yet done as a task of the cluster; returns every point's
        outcome, as sweep.run_sweep does. ``shared``: the workers write the points into
        ``out`` (at the same path on each) instead of streaming them back. Trials done
        are reported by the points as they run (at most every POLL s)."""
        out = Path(out)
        outcomes, todo = sweep.open_sweep(points, out)
        for old in out.glob(f"{INCOMING}*"):  # a point on its way in when an earlier client was interrupted
            shutil.rmtree(old, ignore_errors=True)
        totals = sweep.trial_totals(points)
        run_id = uuid.uuid4().hex[:8]
        topic = f"dilic-sweep-{run_id}"
        running: dict[str, int] = {}  # trials done per running point, as its task reports them
        self.client.subscribe_topic(topic, lambda event: running.__setitem__(event[1]["point"], event[1]["trials"]))
        futures = {}
        for p in todo:
            sha = _sha256(p.config) if p.config is not None else None
            f = self.client.submit(run_point, p.name, p.config, list(p.overrides), keep_trials, sha, topic,
                                   str(out.resolve()) if shared else None, key=f"dilic-point-{run_id}-{p.name}",
                                   pure=False)
            futures[f] = p.name
        lonely = _Lonely(self.wait_workers)
        try:
            while futures:
                for f in [f for f in futures if f.done()]:  # a local look: the client is told of each end
                    if f.status == "cancelled":  # not by us: the scheduler is gone (or was restarted)
                        raise ClusterError(
                            f"lost the Dask scheduler at {self.address} (it stopped, or was restarted); "
                            f"{len(futures)} points not run: run them with "
                            f"dilic sweep --resume {out} --scheduler ADDRESS")
                    name = futures.pop(f)
                    outcomes[name] = self._collect(out, name, f)
                    running.pop(name, None)
                    f.release()
                if on_progress is not None:
                    done = sweep.trials_progress(totals, outcomes, lambda n: running.get(n, 0))
                    on_progress(done, sum(totals.values()), [outcomes[p.name] for p in points if p.name in outcomes])
                if futures and lonely.too_long(self._has_workers):
                    raise ClusterError(
                        f"the scheduler at {self.address} has had no worker (or not answered) for "
                        f"{self.wait_workers:g} s; {len(futures)} points not run: start workers "
                        f"(docs/cluster.md), then run them with dilic sweep --resume {out} --scheduler {self.address}")
                time.sleep(0.2)
        finally:
            if futures:  # interrupted: the tasks still running end their points (run_point: _wanted)
                try:
                    self.client.cancel(list(futures), force=True)
                except Exception:  # a scheduler already gone cancels nothing; its workers' points end with it
                    pass
            try:
                self.client.unsubscribe_topic(topic)
            except Exception:
                pass
        return [outcomes[p.name] for p in points]

    def _has_workers(self) -> bool:
        try:
            return bool(self.workers())
        except Exception:  # no answer within CONNECT_TIMEOUT: as good as no worker
            return False

    def _collect(self, out: Path, name: str, future: Any) -> sweep.Outcome:
        """The outcome of a finished task; its point's folder moved into ``out``, whole."""
        distributed = _distributed()
        if future.status == "error":
            try:
                err = future.exception(timeout=FETCH_TIMEOUT)
            except Exception as lost:  # the scheduler did not answer: the point runs again on resume
                err = lost
            if isinstance(err, distributed.KilledWorker):
                tries = err.allowed_failures + 1
                return sweep.Outcome(name=name, status="killed", seconds=0.0,
                                     reason=f"the worker running it died, {tries} time{'s' if tries > 1 else ''} "
                                            f"(the scheduler gives up after distributed.scheduler.allowed-failures "
                                            f"= {tries - 1}); see the workers' logs")
            return sweep.Outcome(name=name, status="failed", seconds=0.0, reason=f"its task failed: {err!r}")
        if future.status != "finished":
            return sweep.Outcome(name=name, status="failed", seconds=0.0,
                                 reason=f"its task was {future.status} (the scheduler lost it)")
        try:
            res = future.result(timeout=FETCH_TIMEOUT)
        except Exception as err:  # its worker gone with the results, or the network: it runs again on resume
            return sweep.Outcome(name=name, status="failed", seconds=0.0,
                                 reason=f"its results could not be fetched from its worker ({_why(err)})")
        if "error" in res:
            return sweep.Outcome(name=name, status="failed", seconds=0.0, reason=res["error"])
        if "staged" in res:
            staged = Path(res["staged"])
        else:
            staged = Path(tempfile.mkdtemp(prefix=f"{INCOMING}{name}-", dir=out))
            with tarfile.open(fileobj=io.BytesIO(res["tar"])) as tar:
                tar.extractall(staged / "point", filter="data")
        try:
            (out / f".{name}.log").write_bytes(res["log"])
            o = sweep.record(out, name, staged / "point", res["code"], res["seconds"])
            final = out / name
            shutil.rmtree(final, ignore_errors=True)  # nothing recorded there (open_sweep cleared it)
            if (staged / "point").is_dir():
                os.rename(staged / "point", final)
        finally:
            shutil.rmtree(staged, ignore_errors=True)
        if o.status == "failed":
            o.reason += f"; on {res['where']}"
        return o


def _why(err: BaseException) -> str:
    return str(err).splitlines()[0] if str(err) else type(err).__name__


def _probe(address: str, timeout: float) -> None:
    """Ask ``address`` who it is, with a connection of our own, before any Client is
    built: a Client that fails half-built blocks its process's exit for 10 s. Raises
    ClusterError when nothing answers there within ``timeout`` s, or something that is
    not a Dask scheduler does."""
    import asyncio

    from distributed.comm import connect as comm_connect

    async def identity() -> dict:
        try:
            comm = await comm_connect(address, timeout=timeout)
        except (OSError, TimeoutError) as err:
            raise ClusterError(f"cannot reach a Dask scheduler at {address} ({_why(err)}); check --scheduler, "
                               f"and that `dask scheduler` runs there (docs/cluster.md)") from None
        except Exception as err:  # a malformed address, or a server of another protocol
            raise ClusterError(f"no Dask scheduler at {address} ({_why(err)}); check --scheduler: the scheduler's "
                               f"own address, tcp://HOST:PORT (port 8786 by default; not its dashboard's)") from None
        try:
            await comm.write({"op": "identity"})
            return await asyncio.wait_for(comm.read(), timeout)
        finally:
            comm.abort()

    def ask() -> dict:  # in a thread of its own: the caller may be running an event loop (a notebook)
        return asyncio.run(asyncio.wait_for(identity(), 2 * timeout))

    try:  # the handshake has no deadline of its own: a server of another kind may never answer
        with ThreadPoolExecutor(1) as pool:
            who = pool.submit(ask).result()
    except ClusterError:
        raise
    except TimeoutError:
        who = f"no answer within {2 * timeout:g} s"
    except Exception as err:
        who = _why(err)
    if not isinstance(who, dict) or who.get("type") != "Scheduler":
        raise ClusterError(f"{address} is not a Dask scheduler ({str(who)[:100]}); check --scheduler: "
                           f"the scheduler's own address (port 8786 by default; not its dashboard's)")


def connect(address: str, *, connect_timeout: float = CONNECT_TIMEOUT, wait_workers: float = WAIT_WORKERS) -> Cluster:
    """A client of the scheduler at ``address`` (tcp://HOST:PORT) once it has a worker;
    a clear error when it cannot be reached within ``connect_timeout`` s, is not a
    Dask scheduler, or has no worker within ``wait_workers`` s."""
    distributed = _distributed()
    _probe(address, connect_timeout)
    try:
        client = distributed.Client(address, timeout=connect_timeout, set_as_default=False)
    except Exception as err:  # gone since the probe
        raise ClusterError(f"cannot reach a Dask scheduler at {address} ({_why(err)}); check --scheduler, "
                           f"and that `dask scheduler` runs there (docs/cluster.md)") from None
    try:
        client.wait_for_workers(1, timeout=wait_workers)
    except Exception:
        client.close(timeout=connect_timeout)
        raise ClusterError(f"the Dask scheduler at {address} has no worker after {wait_workers:g} s; "
                           f"start one with `dask worker {address}` (docs/cluster.md)") from None
    return Cluster(client, address, wait_workers)
