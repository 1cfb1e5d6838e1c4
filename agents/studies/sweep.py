"""A sweep: a grid of experiments, each run by `dilic simulate` in a process of its
own, one results folder per point under one sweep folder.

    <sweep>/sweep.json          the points (name, config file, overrides), written first
    <sweep>/<point>/            that point's results folder (metrics.csv, ...)
    <sweep>/<point>/sweep-status.json   how the point ended: done, failing (its trials
                                ended on safety stops or divergence), failed or killed
    <sweep>/summary.csv         one row per point (columns: SUMMARY_COLUMNS)
    <sweep>/comparison.png      the worst agent's rms gamma per iteration, per point

A point that fails or is killed is recorded with its reason and the others go
on; resuming runs only the points not yet done. The points run here (run_sweep)
or on a Dask cluster (cluster.py); both start with open_sweep and record each
point's end with record, so that a sweep's folder and its resume are the same
whichever ran it.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

from .. import config as config_mod
from ..core import ends
from ..errors import ConfigError, DilicError
from ..results.folder import csv_text, early_ends, read
from ..results.storage import atomic_write_text

FAILING_EXIT = 3  # dilic simulate's exit status when too many trials ended on safety stops or divergence
SWEEP_VERSION = 1


@dataclass(frozen=True)
class Point:
    name: str  # its folder under the sweep folder
    config: str | None  # experiment TOML file (absolute), None: the paper's
    overrides: tuple[str, ...]  # FIELD=VALUE, applied after the file


def split_values(text: str) -> list[str]:
    """``V1,V2,...`` split on the commas outside brackets and quotes (a value may be a TOML array)."""
    out, depth, quote, cur = [], 0, "", ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
            continue
        cur += ch
    out.append(cur.strip())
    return out


def parse_seeds(text: str) -> list[int]:
    """``0-3`` or ``0,2,5`` (or both: ``0-2,7``)."""
    seeds: list[int] = []
    for part in text.split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m:
            raise ConfigError(f"--seeds {text!r}: give seeds as 0-3 or 0,2,5")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise ConfigError(f"--seeds {text!r}: {lo}-{hi} is an empty range")
        seeds.extend(range(lo, hi + 1))
    return seeds


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.=+-]+", "_", text).strip("_")[:60]


def grid(*, configs: list[Path], sets: list[str], seeds: list[int] | None = None,
         extra: list[str] = ()) -> list[Point]:
    """Every combination of config file (none: the paper's), ``--set FIELD=V1,V2`` values
    and seed; ``extra`` overrides apply to every point. Refuses a bad grid (a
    malformed item, a field given twice, a value no experiment accepts), naming it,
    before anything runs."""
    axes: list[list[tuple[str, str]]] = []
    fields: set[str] = set()
    for item in sets:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected FIELD=V1,V2,..., e.g. --set dt=0.001,0.002")
        field, values = item.split("=", 1)
        field = field.strip()
        if field in fields:
            raise ConfigError(f"--set {field}: given twice; give all its values in one --set {field}=V1,V2")
        fields.add(field)
        vals = [v for v in split_values(values)]
        if not all(vals):
            raise ConfigError(f"--set {item!r}: an empty value; give FIELD=V1,V2 with no empty entry")
        axes.append([(field, v) for v in vals])
    if seeds:
        if "seed" in fields:
            raise ConfigError("--seeds and --set seed=... both given; give one")
        axes.append([("seed", str(s)) for s in seeds])
    files: list[Path | None] = list(configs) or [None]
    points: list[Point] = []
    for f in files:
        for combo in itertools.product(*axes):
            overrides = tuple(extra) + tuple(f"{k}={v}" for k, v in combo)
            name = "-".join([f.stem if f is not None else "paper"] + [_slug(f"{k}={v}") for k, v in combo])
            points.append(Point(name=name, config=str(Path(f).resolve()) if f is not None else None,
                                overrides=overrides))
    names = [p.name for p in points]
    if len(set(names)) != len(names):
        dup = next(n for n in names if names.count(n) > 1)
        raise ConfigError(f"two points would share the folder {dup!r}; give the config files distinct names")
    for p in points:
        try:
            config_mod.load(p.config, list(p.overrides))
        except DilicError as err:
            raise ConfigError(f"point {p.name}: {err}") from None
    return points


def load_points(out: Path) -> list[Point]:
    """The points of the sweep folder ``out`` (its sweep.json)."""
    try:
        data = json.loads((Path(out) / "sweep.json").read_text())
    except FileNotFoundError:
        raise ConfigError(f"{out}: no sweep.json; is it a folder written by dilic sweep?") from None
    return [Point(name=d["name"], config=d["config"], overrides=tuple(d["overrides"])) for d in data["points"]]


@dataclass
class Outcome:
    name: str
    status: str  # done, failing, failed, killed
    reason: str  # why it failed or was killed ("" when done)
    seconds: float


def _status_file(folder: Path) -> Path:
    return folder / "sweep-status.json"


def _outcome(folder: Path) -> Outcome | None:
    try:
        return Outcome(**json.loads(_status_file(folder).read_text()))
    except (FileNotFoundError, ValueError, TypeError):
        return None


def _command(p: Point, folder: Path, keep_trials: int) -> list[str]:
    cmd = [sys.executable, "-m", "dilic.cli.main", "simulate"]
    if p.config is not None:
        cmd.append(p.config)
    for o in p.overrides:
        cmd += ["--set", o]
    return cmd + ["--out", str(folder), "--no-plots", "--keep-trials", str(keep_trials)]


def _trials_done(folder: Path) -> int:
    try:
        with open(folder / "manifest.jsonl", "rb") as f:
            return sum(1 for line in f if b'"record":"trial"' in line)
    except FileNotFoundError:
        return 0


def cache_is_warm() -> bool:
    """numba's disk cache holds the entry kernels of the current kernels.py: parallel
    points can all load them at once, with no warm-up here first. Asked of numba's
    own cache index (it keys entries by a hash of the source, so a file's mtime says
    nothing); any doubt (another numba, no cache) means cold."""
    from ..core import kernels

    try:
        return all(fn._cache._cache_file._load_index()
                   for fn in (kernels.team_trial, kernels.two_link_sample, kernels.filtfilt_columns, kernels.breach))
    except Exception:  # numba's cache internals moved: warm up, as for a cold cache
        return False


def warm_cache() -> None:
    """Compile the kernels once here, so that parallel points load them from the disk cache."""
    from ..services.simulate import simulate

    simulate(experiment=config_mod.load(None, ["iterations=1", "T=0.01", 'trial_length={kind="fixed"}']))


def open_sweep(points: list[Point], out: Path) -> tuple[dict[str, Outcome], list[Point]]:
    """Start or continue the sweep of folder ``out``: writes its sweep.json (or refuses
    one of another grid), and returns the outcomes of the points already done (or
    failing) and the points to run, whose folders (a point cut short) are cleared:
    they run again from the start. Every backend (local processes, a Dask cluster)
    starts here, so that they resume alike."""
    out = Path(out)
    index = out / "sweep.json"
    if index.exists():
        saved = [Point(name=d["name"], config=d["config"], overrides=tuple(d["overrides"]))
                 for d in json.loads(index.read_text())["points"]]
        if saved != points:
            raise ConfigError(f"{out} holds another sweep; choose another --out, or continue it with --resume")
    else:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(index, json.dumps({"version": SWEEP_VERSION, "points": [
            {"name": p.name, "config": p.config, "overrides": list(p.overrides)} for p in points]}, indent=1))
    outcomes: dict[str, Outcome] = {}
    todo: list[Point] = []
    for p in points:
        o = _outcome(out / p.name)
        if o is not None and o.status in ("done", "failing"):
            outcomes[p.name] = o
        else:
            shutil.rmtree(out / p.name, ignore_errors=True)  # a point cut short runs again from the start
            todo.append(p)
    return outcomes, todo


def trial_totals(points: list[Point]) -> dict[str, int]:
    """Each point's number of trials (the progress bar's total)."""
    return {p.name: config_mod.load(p.config, list(p.overrides)).iterations for p in points}


def trials_progress(totals: dict[str, int], outcomes: dict[str, Outcome], running: Callable[[str], int]) -> int:
    """Trials done over the sweep: all of a finished point's, ``running(name)`` of the others'."""
    return sum(totals[n] if n in outcomes else min(running(n), totals[n]) for n in totals)


def record(out: Path, name: str, folder: Path, code: int, seconds: float) -> Outcome:
    """The outcome of point ``name`` whose process ended with exit status ``code``, its
    results in ``folder``; a point done or failing gets its sweep-status.json, written
    last (atomically): a folder without one is a point cut short, run again on resume."""
    o = _finish(out, name, folder, code, seconds)
    if o.status in ("done", "failing"):
        atomic_write_text(_status_file(folder), json.dumps(asdict(o)))
    return o


def run_sweep(*, points: list[Point], out: Path, jobs: int, keep_trials: int = 0,
              on_progress: Callable[[int, int, list[Outcome]], None] | None = None) -> list[Outcome]:
    """Run every point not yet done (``jobs`` at a time); returns every point's outcome.
    ``on_progress(trials done, trials in all, outcomes so far)`` is called ten times a second."""
    out = Path(out)
    outcomes, todo = open_sweep(points, out)
    totals = trial_totals(points)
    running: dict[str, tuple[subprocess.Popen, float, Path]] = {}
    warm = not todo or cache_is_warm()
    try:
        while todo or running:
            # The first point starts at once; the others once this process has the
            # kernels compiled (or loaded from the cache), so that they all load them.
            while todo and len(running) < (jobs if warm else 1):
                p = todo.pop(0)
                folder = out / p.name
                log = open(out / f".{p.name}.log", "wb")
                proc = subprocess.Popen(_command(p, folder, keep_trials), stdout=log, stderr=subprocess.STDOUT,
                                        env={**os.environ, "COLUMNS": "200"})
                log.close()
                running[p.name] = (proc, time.monotonic(), folder)
            if not warm:
                warm_cache()
                warm = True
                continue
            time.sleep(0.1)  # a finished point's slot is refilled within 0.1 s
            for name, (proc, t0, folder) in list(running.items()):
                code = proc.poll()
                if code is None:
                    continue
                del running[name]
                outcomes[name] = record(out, name, folder, code, time.monotonic() - t0)
            if on_progress is not None:
                done = trials_progress(totals, outcomes, lambda n: _trials_done(out / n))
                on_progress(done, sum(totals.values()), [outcomes[p.name] for p in points if p.name in outcomes])
    finally:
        for proc, _, _ in running.values():  # Ctrl-C: end the points still running
            proc.send_signal(signal.SIGTERM)
        for proc, _, _ in running.values():
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
    return [outcomes[p.name] for p in points]


def _finish(out: Path, name: str, folder: Path, code: int, seconds: float) -> Outcome:
    log = out / f".{name}.log"
    text = log.read_text(errors="replace") if log.exists() else ""
    if code == 0:
        log.unlink(missing_ok=True)
        return Outcome(name=name, status="done", reason="", seconds=seconds)
    if code == FAILING_EXIT:
        log.unlink(missing_ok=True)
        early = early_ends(read(folder).rows)
        if early.failing or not early.erring:
            k, first = early.first_failure() or (0, "")
            reason = f"{early.failures} of {early.trials} trials ended on a safety stop or divergence"
        else:
            k, first = early.first_error()
            reason = f"{early.errors} of {early.trials} trials ended as errors"
        return Outcome(name=name, status="failing", seconds=seconds, reason=f"{reason} (first at k = {k}: {first})")
    if code < 0:
        return Outcome(name=name, status="killed", reason=f"killed by signal {signal.Signals(-code).name}",
                       seconds=seconds)
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    why = next((ln for ln in reversed(lines) if "error" in ln.lower()), lines[-1] if lines else f"exit status {code}")
    return Outcome(name=name, status="failed", reason=f"{why} (exit status {code}; log: {log})", seconds=seconds)


# the summary

SUMMARY_COLUMNS = (
    "point", "status", "iterations", "early_ends", "failures", "early_by_kind",
    "rms10_worst", "max50_worst", "rms100_worst", "rms_last_worst", "worst_agent", "reason",
)


def ratio(rows: list[dict], agent: int, k: int, column: str) -> float:
    """``column`` at iteration k over iteration 1, for one agent; NaN unless both trials
    are complete (a trial cut short has a smaller error only because it is shorter)."""
    def value(it: int) -> float:
        r = next((r for r in rows if r["agent"] == agent and r["iteration"] == it), None)
        return r[column] if r is not None and r["status"] == ends.COMPLETE else math.nan

    first, at = value(1), value(k)
    return at / first if first else math.nan


def _worst(values) -> float:
    """The largest ratio, or NaN if any agent's is unknown (an early end)."""
    vs = list(values)
    return math.nan if any(v != v for v in vs) else max(vs)


def summarise(out: Path, outcomes: list[Outcome]) -> list[dict]:
    """One row per point: its outcome, its early ends by cause, and its worst agent's
    ratios to iteration 1: rms gamma at k = 10 and 100 (and the last), max |gamma| at k = 50
    (complete trials only: a ratio involving an early-ended trial is NaN, shown as -)."""
    rows = []
    for o in outcomes:
        row: dict = {c: "" for c in SUMMARY_COLUMNS}
        row.update(point=o.name, status=o.status, reason=o.reason)
        try:
            res = read(Path(out) / o.name)
        except (FileNotFoundError, ValueError):
            rows.append(row)
            continue
        early = early_ends(res.rows)
        last = max(res.iterations)
        worst = {}
        for i in res.agents:
            worst[i] = (ratio(res.rows, i, 100, "gamma_rms"), ratio(res.rows, i, 50, "gamma_max"),
                        ratio(res.rows, i, 10, "gamma_rms"), ratio(res.rows, i, last, "gamma_rms"))
        key = lambda i: tuple(-x if x == x else -math.inf for x in worst[i])  # noqa: E731 (NaN sorts last)
        w = min(worst, key=key)
        row.update(iterations=len(res.iterations), early_ends=len(early.statuses), failures=early.failures,
                   early_by_kind=" ".join(f"{k.replace(' ', '_')}={n}" for k, n in early.by_kind.items()),
                   rms10_worst=_worst(v[2] for v in worst.values()), max50_worst=_worst(v[1] for v in worst.values()),
                   rms100_worst=_worst(v[0] for v in worst.values()), rms_last_worst=_worst(v[3] for v in worst.values()),
                   worst_agent=w)
        rows.append(row)
    return rows


def summary_csv(rows: list[dict]) -> str:
    return csv_text(SUMMARY_COLUMNS, rows)


def comparison_plot(out: Path, outcomes: list[Outcome], path: Path) -> None:
    """The worst agent's rms gamma relative to iteration 1, per iteration, one line per point;
    early-ended trials marked by cause."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 5.5), layout="constrained")
    marks = {ends.SAFETY: "x", ends.DIVERGED: "X", ends.STOPPED: "|", ends.LOST: "v", ends.TIMEOUT: "1",
             ends.ERROR: "*"}
    seen: set[str] = set()
    for o in outcomes:
        try:
            res = read(Path(out) / o.name)
        except (FileNotFoundError, ValueError):
            continue
        its = res.iterations
        curve = []
        for k in its:
            rs = [r for r in res.rows if r["iteration"] == k]
            curve.append(max(ratio(res.rows, r["agent"], k, "gamma_rms") for r in rs))
        (line,) = ax.semilogy(its, curve, lw=1, label=o.name if len(outcomes) <= 12 else None)
        for k, text in early_ends(res.rows).statuses.items():
            kind = ends.kind_of(text)
            ax.plot([k], [curve[its.index(k)]], marks.get(kind, "o"), color=line.get_color(), ms=5,
                    label=kind if kind not in seen else None)
            seen.add(kind)
    ax.set_xlabel("iteration k")
    ax.set_ylabel("worst agent's rms gamma(k) / rms gamma(1)")
    ax.xaxis.get_major_locator().set_params(integer=True)
    ax.grid(True, which="both", alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7, ncol=2)
    fig.savefig(path, dpi=120)
    plt.close(fig)
