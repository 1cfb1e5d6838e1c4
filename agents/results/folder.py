"""The results folder of a run, and reading it back.

    config.toml          the resolved experiment (loads back to the same model), its
                         model files named as their copies in arms/
    arms/                the URDF and MJCF files of the arms, copied (the folder is
                         the whole run: `dilic simulate DIR/config.toml` runs it again
                         anywhere); agent-I.json for a URDF arm: its joints, the
                         regressor's base-parameter columns and their scales, the
                         input scale D and the URDF's own theta, so that the learned
                         theta can be read (docs/plants.md)
    manifest.jsonl       the run's journal, append-only and fsynced line by line:
                         the run (its id), each recorded trial with its rows,
                         each resume; `dilic coordinator --resume` reads it
    metrics.csv          one row per iteration and agent (columns: metrics.COLUMNS, then
                         metrics.TIMING_COLUMNS in a paced run)
    trials/trial-KKKK.zip  per trial: t, and per agent q, qd, tau_l, gamma, delta,
                         tau (executed samples) and the learned profiles after it,
                         float32 unless the run was started with trial_dtype
                         "float64" (storage.trial_bytes; read with Results.trial;
                         a folder of an earlier dilic has float64 trial-KKKK.npz)
    checkpoints/agent-I.npz  each agent's own learned profiles (written by the agent)
    plots/               figures as PNG and PDF (dilic.agents.results.plots)

Every other file is written atomically (dilic.agents.results.storage). A trial counts
as recorded once its manifest line is on disk (its trials/ file is written
first, metrics.csv after).
"""

from __future__ import annotations

import csv
import hashlib
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..config.experiment import Experiment, load_text
from ..core import ends
from ..core.metrics import TrialResult
from ..core.metrics import COLUMNS, TIMING_COLUMNS, columns, sample_times
from ..errors import ConfigError
from .storage import TRIAL_DTYPES, Manifest, atomic_write_text, read_trial, save_trial


def trial_file(out: Path, iteration: int) -> Path:
    return out / "trials" / f"trial-{iteration:04d}.zip"


def _legacy_trial_file(out: Path, iteration: int) -> Path:
    """Where a results folder of dilic before trial files were zstd'd kept trial k (float64 .npz)."""
    return out / "trials" / f"trial-{iteration:04d}.npz"


def checkpoint_file(out: Path, agent: int) -> Path:
    return out / "checkpoints" / f"agent-{agent}.npz"


def _row_text(row: dict, columns: tuple[str, ...] = COLUMNS) -> list[str]:
    # repr of a float is the shortest text that reads back to the same float
    # a row of an unpaced trial in a run paced later has no timing: empty cells
    return [repr(v) if isinstance(v := row.get(c, ""), float) else str(v) for c in columns]


MANIFEST_VERSION = 1


def _sha256(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


class ResultsWriter:
    """Writes a results folder as the trials come in; :meth:`resume` reopens one."""

    def __init__(self, out: Path, experiment: Experiment, run: str = "", *, keep_trials: int = 1,
                 trial_dtype: str = "float32", _resumed: list[dict] | None = None) -> None:
        """``keep_trials``: write the time series (trials/) of every keep_trials-th trial,
        the first and the last among them (1: all, 0: none); metrics are kept for every trial.
        ``trial_dtype``: "float32" (the default: 6e-8 of each number, a quarter of the
        size) or "float64" (every number exactly as computed) for the trials' float series.
        Both are kept in the manifest: a resumed run goes on as it started."""
        if trial_dtype not in TRIAL_DTYPES:
            raise ConfigError(f"trial dtype {trial_dtype!r}: give one of {', '.join(TRIAL_DTYPES)}")
        self.out, self.exp, self.run = Path(out), experiment, run
        self.keep_trials, self.trial_dtype = keep_trials, trial_dtype
        self.manifest = Manifest(self.out / "manifest.jsonl")
        self.rows: list[dict] = []
        if _resumed is not None:
            self.rows = _resumed
            return
        for name in ("metrics.csv", "manifest.jsonl"):
            if (self.out / name).exists():
                raise ConfigError(f"{self.out} already holds a run ({name}); choose another --out, "
                                  f"or continue that run with --resume {self.out}")
        self.out.mkdir(parents=True, exist_ok=True)
        text = experiment.to_toml(self._copy_model_files(experiment))
        atomic_write_text(self.out / "config.toml", text)
        self.manifest.append({"record": "run", "version": MANIFEST_VERSION, "run": run, "experiment": experiment.name,
                              "iterations": experiment.iterations, "config_sha256": _sha256(text),
                              "keep_trials": keep_trials, "trial_dtype": trial_dtype})

    def _copy_model_files(self, experiment: Experiment) -> dict[str, str]:
        """Copy the arms' model files into arms/; their paths -> the copies' names, relative."""
        names: dict[str, str] = {}
        for path in experiment.model_files():
            name = Path(path).name
            if name in names.values():  # two files of one name: the second one's parent folder tells them apart
                name = f"{Path(path).parent.name}-{name}"
            (self.out / "arms").mkdir(exist_ok=True)
            atomic_write_text(self.out / "arms" / name, Path(path).read_text())
            names[path] = f"arms/{name}"
        return names

    def write_models(self, models: dict[int, dict]) -> None:
        """arms/agent-I.json: what each URDF agent's theta means (``models``: agent -> its
        joints, columns, column scales, input scale and the model's own theta)."""
        import json

        for i, info in models.items():
            (self.out / "arms").mkdir(exist_ok=True)
            atomic_write_text(self.out / "arms" / f"agent-{i}.json", json.dumps(info, indent=1) + "\n")

    def discard(self) -> bool:
        """Remove the folder of a run that recorded no trial (its coordinator gave up
        waiting for the team), so that the same --out can be used again: only the files
        this writer made, and the folder if nothing else is left in it. True if removed."""
        if self.recorded or self.manifest.path.parent != self.out:
            return False
        for name in ("manifest.jsonl", "config.toml"):
            (self.out / name).unlink(missing_ok=True)
        for copy in (self.out / "arms").glob("*") if (self.out / "arms").is_dir() else ():
            copy.unlink()
        for sub in ("trials", "checkpoints", "plots", "arms"):
            try:
                (self.out / sub).rmdir()
            except OSError:
                pass
        try:
            self.out.rmdir()
        except OSError:
            pass
        return True

    @classmethod
    def resume(cls, out: Path) -> ResultsWriter:
        """Reopen the folder of an interrupted run: its experiment, run id and the
        trials its manifest records (metrics.csv is rewritten from those)."""
        out = Path(out)
        config = out / "config.toml"
        if not config.exists() or not (out / "manifest.jsonl").exists():
            raise ConfigError(f"{out}: no config.toml and manifest.jsonl here; --resume takes the folder "
                              "of a run that `dilic simulate`, `dilic run` or `dilic coordinator` started")
        text = config.read_text()
        try:
            records = Manifest(out / "manifest.jsonl").read()
        except ValueError as err:
            raise ConfigError(f"{err}; the manifest must not be edited by hand") from None
        head = records[0] if records else {}
        if head.get("record") != "run" or head.get("version") != MANIFEST_VERSION:
            raise ConfigError(f"{out / 'manifest.jsonl'}: does not start with a version-{MANIFEST_VERSION} run record")
        if head.get("config_sha256") != _sha256(text):
            raise ConfigError(f"{config} was changed after the run started; restore it, or start a new run "
                              "with this configuration")
        exp = load_text(text, out)
        rows: list[dict] = []
        done = 0
        for rec in records[1:]:
            if rec.get("record") == "trial":
                if rec["iteration"] != done + 1:
                    raise ConfigError(f"{out / 'manifest.jsonl'}: trial {rec['iteration']} follows trial {done}")
                done = rec["iteration"]
                rows.extend(rec["rows"])
        # a run recorded before these were kept: every trial, as float64
        writer = cls(out, exp, head["run"], keep_trials=head.get("keep_trials", 1),
                     trial_dtype=head.get("trial_dtype", "float64"), _resumed=rows)
        atomic_write_text(out / "metrics.csv", metrics_csv(rows))
        writer.manifest.append({"record": "resume", "next": done + 1})
        return writer

    @property
    def recorded(self) -> int:
        """The last trial recorded (0: none)."""
        return self.rows[-1]["iteration"] if self.rows else 0

    def add(self, result: TrialResult) -> list[dict]:
        """Record one trial; returns its metrics rows (one per agent)."""
        dt = self.exp.dt
        arrays: dict[str, np.ndarray] = {
            "iteration": np.array(result.iteration),
            "samples_drawn": np.array(result.samples),
        }
        longest = max(a.report.samples for a in result.agents.values())
        arrays["t"] = sample_times(longest, dt)
        for i, a in sorted(result.agents.items()):
            rep = a.report
            for name in ("q", "qd", "tau_l", "tau", "delta", "alpha", "theta", "sigma", "r"):
                arrays[f"agent{i}/{name}"] = getattr(rep, name)
            arrays[f"agent{i}/gamma"] = a.gamma
            arrays[f"agent{i}/base"] = np.array(rep.base)  # the trial whose profiles it started from
        rows = result.rows(dt)
        k, every = result.iteration, self.keep_trials
        if every > 0 and ((k - 1) % every == 0 or k == self.exp.iterations):
            save_trial(trial_file(self.out, k), arrays, self.trial_dtype, exact={"t"})  # t = s dt exactly
        self.manifest.append({"record": "trial", "iteration": result.iteration, "rows": rows})
        self.rows.extend(rows)
        atomic_write_text(self.out / "metrics.csv", metrics_csv(self.rows))
        return rows


def metrics_csv(rows: list[dict]) -> str:
    return csv_text(columns(rows), rows)


def csv_text(columns: tuple[str, ...], rows: list[dict]) -> str:
    """A CSV table of ``rows`` under ``columns``, floats at full precision."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for row in rows:
        w.writerow(_row_text(row, columns))
    return buf.getvalue()


@dataclass
class Results:
    """A results folder read back."""

    out: Path
    experiment: Experiment
    rows: list[dict]

    @property
    def agents(self) -> list[int]:
        return sorted({r["agent"] for r in self.rows})

    @property
    def iterations(self) -> list[int]:
        return sorted({r["iteration"] for r in self.rows})

    def series(self, agent: int, column: str) -> tuple[np.ndarray, np.ndarray]:
        """(iterations, values of ``column``) for one agent."""
        rs = [r for r in self.rows if r["agent"] == agent]
        return np.array([r["iteration"] for r in rs]), np.array([r[column] for r in rs])

    def has_trial(self, iteration: int) -> bool:
        """Whether the folder kept trial ``iteration``'s time series (``--keep-trials``)."""
        return trial_file(self.out, iteration).exists() or _legacy_trial_file(self.out, iteration).exists()

    def trial(self, iteration: int) -> dict[str, np.ndarray]:
        """Trial ``iteration``'s arrays: "t", "iteration", "samples_drawn", and per agent
        "agentI/q", "qd", "tau_l", "tau", "gamma", "delta" (samples x joints), "alpha",
        "theta", "sigma", "r" (the profiles after the trial) and "base". Float series come
        as float64 whatever the run stored (``trial_dtype``). FileNotFoundError when the
        folder did not keep that trial."""
        path = trial_file(self.out, iteration)
        if not path.exists() and _legacy_trial_file(self.out, iteration).exists():
            with np.load(_legacy_trial_file(self.out, iteration)) as z:
                return {k: z[k] for k in z.files}
        return read_trial(path)


def read(out: str | Path) -> Results:
    """Read a results folder; raises FileNotFoundError naming what is missing."""
    out = Path(out)
    for name in ("config.toml", "metrics.csv"):
        if not (out / name).exists():
            raise FileNotFoundError(f"{out / name}: not found; is {out} a dilic results folder?")
    exp = load_text((out / "config.toml").read_text(), out)
    rows = []
    with open(out / "metrics.csv", newline="") as f:
        for rec in csv.DictReader(f):
            row: dict = {}
            for c in COLUMNS:
                v = rec[c]
                row[c] = int(v) if c in ("iteration", "agent", "samples") else v if c == "status" else float(v)
            for c in TIMING_COLUMNS:
                if rec.get(c):  # an unpaced trial of a run paced later has empty cells: no timing
                    v = rec[c]
                    row[c] = int(v) if c in ("periods", "missed_periods") and v.isdigit() else float(v)
            rows.append(row)
    return Results(out=out, experiment=exp, rows=rows)


@dataclass
class AgentSummary:
    """One agent's learning over the complete trials of a run (an early-ended trial's
    error is over a shorter time and would read as learning)."""

    agent: int
    first: int | None  # the first complete iteration (None: no complete trial)
    last: int | None  # the last complete iteration
    first_rms: float
    last_rms: float
    ratio: float  # last / first
    below_5pc: int | None  # first complete iteration with rms < 5 % of the first's


@dataclass
class EarlyEnds:
    """The trials of a run that ended before their drawn length, by cause."""

    trials: int  # iterations in the run
    statuses: dict[int, str]  # iteration -> its status, for those that did not complete

    @property
    def by_kind(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for text in self.statuses.values():
            k = ends.kind_of(text)
            out[k] = out.get(k, 0) + 1
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))

    def _count(self, kinds: tuple[str, ...]) -> int:
        return sum(1 for t in self.statuses.values() if ends.kind_of(t) in kinds)

    def _first(self, kinds: tuple[str, ...]) -> tuple[int, str] | None:
        return next(((k, t) for k, t in sorted(self.statuses.items()) if ends.kind_of(t) in kinds), None)

    @property
    def failures(self) -> int:
        """Trials ended by the law and the plant: a safety stop or a divergence."""
        return self._count(ends.FAILURES)

    @property
    def failing(self) -> bool:
        """More than 10 % of the trials ended on a safety stop or a divergence: not learning."""
        return self.failures > 0.1 * self.trials

    def first_failure(self) -> tuple[int, str] | None:
        return self._first(ends.FAILURES)

    @property
    def errors(self) -> int:
        """Trials ended by an agent's own code or its robot failing (``error``: a driver,
        a robot behind ROS 2 that did not answer)."""
        return self._count((ends.ERROR,))

    @property
    def erring(self) -> bool:
        """More than 10 % of the trials ended as errors: the run did not do what was asked."""
        return self.errors > 0.1 * self.trials

    def first_error(self) -> tuple[int, str] | None:
        return self._first((ends.ERROR,))


@dataclass
class AgentTiming:
    """How one agent kept the periods of a paced run, over its trials."""

    agent: int
    trials: int  # paced trials it reported on
    periods: int
    missed: int
    late_p50: float  # median of its trials' median lateness [us]
    late_p99: float  # the worst of its trials' p99 [us]
    late_max: float  # [us]
    clock_offset: float  # its last measured offset from the coordinator's clock [us] (nan: not measured)

    @property
    def missed_share(self) -> float:
        return self.missed / self.periods if self.periods else 0.0


MISSED_FAILING = 0.01  # a paced run in which an agent missed more than this share of its periods failed


def timing(rows: list[dict]) -> list[AgentTiming]:
    """Per agent, the periods of the paced trials of ``rows`` (empty: not a paced run)."""
    out = []
    for i in sorted({r["agent"] for r in rows}):
        rs = [r for r in rows if r["agent"] == i and isinstance(r.get("periods"), int)]
        if not rs:
            continue
        offsets = [r["clock_offset_us"] for r in rs if not math.isnan(r["clock_offset_us"])]
        out.append(AgentTiming(
            agent=i, trials=len(rs), periods=sum(r["periods"] for r in rs), missed=sum(r["missed_periods"] for r in rs),
            late_p50=float(np.median([r["lateness_p50_us"] for r in rs])),
            late_p99=max(r["lateness_p99_us"] for r in rs), late_max=max(r["lateness_max_us"] for r in rs),
            clock_offset=offsets[-1] if offsets else float("nan")))
    return out


def early_ends(rows: list[dict]) -> EarlyEnds:
    statuses: dict[int, str] = {}
    for r in sorted(rows, key=lambda r: (r["iteration"], r["agent"])):
        if r["status"] != ends.COMPLETE and r["iteration"] not in statuses:
            statuses[r["iteration"]] = r["status"]
    return EarlyEnds(trials=len({r["iteration"] for r in rows}), statuses=statuses)


def summarise(rows: list[dict]) -> list[AgentSummary]:
    """Per agent, first and last rms gamma and the ratios, over complete trials only."""
    early = early_ends(rows).statuses
    out = []
    for i in sorted({r["agent"] for r in rows}):
        rs = sorted((r for r in rows if r["agent"] == i and r["iteration"] not in early), key=lambda r: r["iteration"])
        if not rs:
            nan = float("nan")
            out.append(AgentSummary(agent=i, first=None, last=None, first_rms=nan, last_rms=nan, ratio=nan,
                                    below_5pc=None))
            continue
        first, last = rs[0]["gamma_rms"], rs[-1]["gamma_rms"]
        below = next((r["iteration"] for r in rs if r["gamma_rms"] < 0.05 * first), None)
        out.append(AgentSummary(agent=i, first=rs[0]["iteration"], last=rs[-1]["iteration"], first_rms=first,
                                last_rms=last, ratio=last / first if first else float("nan"), below_5pc=below))
    return out
