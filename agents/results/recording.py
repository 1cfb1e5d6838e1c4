"""Recording a team's bus traffic to MCAP, reading it back, replaying it.

A :class:`Recorder` is a subscriber of its own on ``dilic/<experiment>/**`` (never
an agent's control loop): every message it receives is written as JSON on one
MCAP channel per key, with one JSON schema per message kind (``dilic.<kind>``, the
names the live view uses too), so that Foxglove and PlotJuggler open the file. A
recording made by the coordinator (``--record`` on ``dilic run`` and ``dilic
coordinator``) also holds the experiment, in the metadata record
``dilic.experiment``: its metrics can then be recomputed from the recording alone
(:func:`recorded_metrics`).

Time. A recorder that knows the experiment (the coordinator's) stamps every
message with the team's simulated time (:class:`SimulatedTime`): trial k's sample
s at ((k - 1) S + s) dt, so that trial k starts at (k - 1) T and the trials follow
each other on one time line, and each state carries the trial's own time ``t`` =
s dt in its JSON. Foxglove and PlotJuggler then plot q against time with no
arithmetic, and a replay plays the run at the pace of its simulation. The
metadata record ``dilic.time`` says which clock a file holds. A plain `dilic
record` knows the team only from the wire: each trial start carries dt and S, so
from the first one it sees it is on the simulated time too (what came before it
waits, then goes out on it). A recording in which no trial started keeps the wall
clock the messages came at.

Profiles. The default, ``json``, is the above. ``ros2`` (``--profile ros2``,
:mod:`.ros2_profile`) writes MCAP's ros2 profile instead, which ROS 2 tools read:
each state as a ``sensor_msgs/msg/JointState`` too, every message as a
``std_msgs/msg/String`` of the same JSON (so :func:`read`, :func:`replay` and
:func:`recorded_metrics` take either profile and give the same messages), and a
coordinator's recording each trial's metrics.

The ``mcap`` package (the format's reference Python library: a writer and a
reader, pure Python with lz4/zstd) writes and reads the files.
"""

from __future__ import annotations

import dataclasses
import json
import threading
import time
import typing
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dilic.protocol import messages as wire
from dilic.protocol.messages import (
    KINDS, PROTOCOL_VERSION, AgentReport, AgentState, Halted, Message, Status, TrialEnd, TrialStart, validate,
)

from ..config.experiment import Experiment, parse
from ..core.metrics import TrialResult, agent_result, reference_table
from ..errors import DilicError
from ..transport.bus import Bus

PROFILES = ("json", "ros2")  # of a recording: --profile
EXPERIMENT_METADATA = "dilic.experiment"
WAIT_LIMIT = 200_000  # messages a plain recorder holds while it waits for a trial start (dt)
TIME_METADATA = "dilic.time"  # {"clock": "simulated", "dt": ..., "samples": ...} or {"clock": "wall"}


def to_json(value):
    """A message (or a part of one) as JSON values: arrays as nested lists."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if hasattr(value, "model_dump"):
        return value.model_dump(mode="json")
    if dataclasses.is_dataclass(value):
        return {f.name: to_json(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, (list, tuple)):
        return [to_json(v) for v in value]
    return value


def _type_schema(tp) -> dict:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Annotated:
        return _type_schema(args[0])
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return {"anyOf": [_type_schema(a) for a in args]}
    if origin is typing.Literal:
        return {"enum": list(args)}
    if origin is list:
        return {"type": "array", "items": _type_schema(args[0]) if args else {}}
    if tp is np.ndarray:
        return {"type": "array", "description": "float64 array, nested lists (samples first)"}
    if tp is type(None):
        return {"type": "null"}
    if tp is bool:
        return {"type": "boolean"}
    if tp is int:
        return {"type": "integer"}
    if tp is float:
        return {"type": "number"}
    if tp is str:
        return {"type": "string"}
    if dataclasses.is_dataclass(tp):
        return schema_of(tp)
    if hasattr(tp, "model_json_schema"):
        return tp.model_json_schema()
    return {}


def schema_of(cls: type) -> dict:
    """The JSON schema of a message class (its fields and their types)."""
    hints = typing.get_type_hints(cls, globalns=vars(wire), include_extras=True)
    fields = dataclasses.fields(cls)
    return {"title": cls.__name__, "type": "object",
            "properties": {f.name: _type_schema(hints[f.name]) for f in fields},
            "required": [f.name for f in fields if f.default is dataclasses.MISSING
                         and f.default_factory is dataclasses.MISSING]}


TRIAL_TIME = "t"  # the field a recorded or live state adds to the wire's: the trial's time s dt [s]


def schema_name(kind: str) -> str:
    """The schema name of a message kind, in a recording and in the live view."""
    return f"dilic.{kind}"


def recorded_schema(kind: str) -> dict:
    """The JSON schema of a message kind as recorded and served live: the wire's, and a
    state's trial time ``t`` (present when the recorder knows dt)."""
    schema = schema_of(KINDS[kind])
    if kind == "state":
        schema["properties"][TRIAL_TIME] = {
            "type": "number", "description": "the trial's simulated time t_s = sample dt [s] (not on the wire)"}
    return schema


class SimulatedTime:
    """The team's simulated time of a message, in ns: trial k's sample s at
    ((k - 1) S + s) dt (trial k starts at (k - 1) T, a short trial leaves the rest of
    its T empty). A state is at its sample, a trial's start at its sample 0, its end,
    an agent's halt and report after their last sample; a message of no sample of its
    own (a hello, a stop, the experiment's end) at the latest time given so far. A
    message's own time is a function of the message alone, not of the order in which
    messages came: states over the agents' links and the coordinator's messages over
    its own get the same times however they interleave."""

    def __init__(self, dt: float, samples: int) -> None:
        self.dt, self.samples = dt, samples  # [s], S of the nominal trial
        self.now = 0  # the latest time given [ns]

    def of(self, msg: Message) -> int:
        own = self._own(msg)
        if own is None:
            return self.now
        self.now = max(self.now, own)
        return own

    def _own(self, msg: Message) -> int | None:
        if isinstance(msg, AgentState):
            s = msg.sample
        elif isinstance(msg, (TrialEnd, Halted, AgentReport)):
            s = msg.samples
        elif isinstance(msg, TrialStart):
            s = 0
        elif isinstance(msg, Status) and msg.iteration > 0:
            s = msg.sample
        else:
            return None
        return round(((msg.iteration - 1) * self.samples + s) * self.dt * 1e9)

    def trial_time(self, msg: AgentState) -> float:
        """t_s = s dt of a state [s] (ALGORITHM.md section 6)."""
        return msg.sample * self.dt


def recorded_json(msg: Message, clock: SimulatedTime | None) -> bytes:
    """A message as a recording and the live view hold it: the wire's fields as JSON,
    and a state's trial time when ``clock`` knows dt."""
    data = to_json(msg)
    if clock is not None and isinstance(msg, AgentState):
        data[TRIAL_TIME] = clock.trial_time(msg)
    return json.dumps(data).encode()


def check_profile(profile: str) -> None:
    """Refuse a profile that is not one, or whose extra is not installed (DilicError, one line)."""
    if profile not in PROFILES:
        raise DilicError(f"--profile {profile}: give one of {', '.join(PROFILES)}")
    if profile == "ros2":
        from .ros2_profile import typestore

        typestore()


class Recorder:
    """Writes every message under ``dilic/<name>/`` that ``bus`` delivers to ``path``,
    stamped with the simulated time: the ``experiment``'s, or without it (a plain
    `dilic record`) that of the first trial start that comes (its dt and S); with no
    trial start at all, the wall clock. ``profile``: "json"
    (the default) or "ros2" (:mod:`.ros2_profile`)."""

    def __init__(self, path: str | Path | None, name: str, bus: Bus, experiment: Experiment | None = None,
                 profile: str = "json", sink=None) -> None:
        check_profile(profile)  # before the file is made
        self.messages, self.received = 0, 0  # written, and come
        self._ros2 = self._writer = self._file = None
        if sink is not None:  # no file: the ros2 profile's messages go to the sink (`dilic ros2`)
            from .ros2_profile import Ros2Channels

            self.path = None
            self._ros2 = Ros2Channels(sink, experiment)
        else:
            from mcap.writer import Writer

            self.path = Path(path)
            try:
                self._file = open(self.path, "wb")
            except OSError as err:
                raise DilicError(f"--record {path}: cannot write it ({err.strerror})") from None
            self._writer = Writer(self._file)
            self._writer.start(profile="" if profile == "json" else profile,
                               library=f"dilic (protocol {PROTOCOL_VERSION})")
            if profile == "ros2":
                from .ros2_profile import McapSink, Ros2Channels

                self._ros2 = Ros2Channels(McapSink(self._writer), experiment)
        self.clock: SimulatedTime | None = None
        # Without the experiment (a plain `dilic record`), the first trial start tells dt
        # and S: the messages before it wait here, then go out on the simulated time too.
        # None came (a recording of no trial): they go out on the wall clock they came at.
        self._waiting: list[tuple[str, Message, int]] | None = [] if experiment is None else None
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._closed = False
        if experiment is not None:
            self._metadata(EXPERIMENT_METADATA, {"toml": experiment.to_toml(), "protocol": str(PROTOCOL_VERSION)})
            self._on_time(SimulatedTime(experiment.dt, experiment.samples))
        bus.subscribe(f"dilic/{name}/**", self._on_message)

    def _metadata(self, name: str, data: dict[str, str]) -> None:
        if self._writer is not None:  # a file's; a sink has none
            self._writer.add_metadata(name, data)

    def _on_time(self, clock: SimulatedTime) -> None:
        self.clock = clock
        self._metadata(TIME_METADATA, {"clock": "simulated", "dt": repr(clock.dt), "samples": str(clock.samples)})

    def _on_message(self, key: str, msg: Message) -> None:
        if self._closed:
            return
        self.received += 1
        if self._waiting is not None:
            if isinstance(msg, TrialStart) and msg.dt > 0 and msg.nominal > 0:
                self._on_time(SimulatedTime(msg.dt, msg.nominal))
                waiting, self._waiting = self._waiting, None
                for k, m, _ in waiting:
                    self._write(k, m, self.clock.of(m))
            elif len(self._waiting) < WAIT_LIMIT:
                self._waiting.append((key, msg, time.time_ns()))
                return
            else:  # no trial start in all this: the wall clock, from here on
                self._metadata(TIME_METADATA, {"clock": "wall"})
                waiting, self._waiting = self._waiting, None
                for k, m, t in waiting:
                    self._write(k, m, t)
        self._write(key, msg, time.time_ns() if self.clock is None else self.clock.of(msg))

    def _write(self, key: str, msg: Message, now: int) -> None:
        if self._ros2 is not None:
            self._ros2.add(key, msg, recorded_json(msg, self.clock), now, self.messages)
            self.messages += 1
            return
        kind = msg.kind
        if kind not in self._schemas:
            self._schemas[kind] = self._writer.register_schema(
                name=schema_name(kind), encoding="jsonschema", data=json.dumps(recorded_schema(kind)).encode())
        if key not in self._channels:
            self._channels[key] = self._writer.register_channel(topic=key, message_encoding="json",
                                                                schema_id=self._schemas[kind])
        self._writer.add_message(channel_id=self._channels[key], log_time=now, publish_time=now,
                                 data=recorded_json(msg, self.clock), sequence=self.messages)
        self.messages += 1

    def until_quiet(self, bus: Bus, quiet: float = 1.0, limit: float = 10.0,
                    stop: threading.Event | None = None) -> None:
        """Let ``bus`` deliver until no message came for ``quiet`` s (or ``limit`` s
        passed, or ``stop`` is set). A recorder linked to each agent gets the
        coordinator's end on one link and the agents' last reports on theirs: sent
        before the end, they may arrive after it."""
        deadline, seen, last = time.monotonic() + limit, self.received, time.monotonic()
        while not (stop is not None and stop.is_set()) and time.monotonic() < deadline \
                and time.monotonic() - last < quiet:
            bus.idle(min(0.05, quiet))
            if self.received != seen:
                seen, last = self.received, time.monotonic()

    def close(self) -> None:
        if not self._closed:
            if self._waiting is not None:  # no trial start came: the wall clock the messages came at
                self._metadata(TIME_METADATA, {"clock": "wall"})
                waiting, self._waiting = self._waiting, None
                for k, m, t in waiting:
                    self._write(k, m, t)
            self._closed = True
            if self._ros2 is not None:
                self._ros2.close(time.time_ns() if self.clock is None else self.clock.now, self.messages)
            if self._writer is not None:
                self._writer.finish()
                self._file.close()


@dataclass
class Recorded:
    key: str
    time_ns: int
    message: Message


def read(path: str | Path) -> tuple[Experiment | None, Iterator[Recorded]]:
    """The experiment a recording holds (None if it was made without one) and its
    messages in the order they were recorded, validated as on the wire."""
    from mcap.reader import make_reader

    path = Path(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        ros2 = reader.get_header().profile == "ros2"
        meta = [m for m in reader.iter_metadata() if m.name == EXPERIMENT_METADATA]
    import tomllib
    exp = parse(tomllib.loads(meta[0].metadata["toml"])) if meta else None
    payload = None
    if ros2:  # the dilic messages are the String channels that name their key
        from .ros2_profile import KEY_METADATA, payload_reader

        payload = payload_reader()

    def messages() -> Iterator[Recorded]:
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
                if payload is None:
                    key, data = channel.topic, json.loads(message.data)
                elif KEY_METADATA in channel.metadata:
                    key, data = channel.metadata[KEY_METADATA], json.loads(payload(message.data))
                else:
                    continue  # a JointState or a metric: made from the bus's messages, not one of them
                data.pop(TRIAL_TIME, None)  # the recording's, not the wire's
                yield Recorded(key=key, time_ns=message.log_time, message=validate(data["kind"], data))

    return exp, messages()


def trial_rows(exp: Experiment, k: int, reports: dict[int, AgentReport]) -> list[dict]:
    """The metrics.csv rows of trial k from its agents' reports (the coordinator's
    computation, section 8)."""
    q0, q0d = reference_table(exp.reference, exp.samples, exp.dt)
    lam = exp.gains_at(k).lam
    agents = {i: agent_result(rep, q0, q0d, exp.agent(i).offset, lam, exp.dt) for i, rep in reports.items()}
    any_rep = next(iter(agents.values())).report
    return TrialResult(iteration=k, samples=any_rep.samples, trial_length=any_rep.samples * exp.dt,
                       agents=agents, executed=any_rep.samples, status=any_rep.status).rows(exp.dt)


def recorded_metrics(path: str | Path, experiment: Experiment | None = None) -> list[dict]:
    """The metrics.csv rows of a recorded run, from its agents' reports: the
    coordinator's computation (section 8), on the recording alone when it holds its
    experiment (a coordinator's ``--record``), else on ``experiment``."""
    exp, msgs = read(path)
    exp = experiment or exp
    if exp is None:
        raise DilicError(f"{path} holds no experiment (it was recorded by `dilic record`): give its configuration")
    reports: dict[int, dict[int, AgentReport]] = {}
    for rec in msgs:
        if isinstance(rec.message, AgentReport):
            reports.setdefault(rec.message.iteration, {})[rec.message.agent] = rec.message
    return [row for k in sorted(reports) for row in trial_rows(exp, k, reports[k])]


def replay(path: str | Path, bus: Bus, speed: float = 1.0, on_message: Callable[[Recorded], None] | None = None) -> int:
    """Publish a recording's messages on ``bus`` with their recorded timing (``speed``
    times faster) from its first trial's start on: the simulated time of a coordinator's
    recording, so that a trial of T s takes T s, the wall clock of a plain `dilic
    record`. What came before the first trial (the agents' hellos) goes at once: a
    resumed run's recording starts at trial k's time, (k - 1) T after its hellos'.
    Returns how many were published."""
    _, msgs = read(path)
    start_wall, start_rec, started, count = time.monotonic(), None, False, 0
    for rec in msgs:
        if start_rec is None or (not started and isinstance(rec.message, TrialStart)):
            start_wall, start_rec = time.monotonic(), rec.time_ns
            started = isinstance(rec.message, TrialStart)
        wait = (rec.time_ns - start_rec) / 1e9 / speed - (time.monotonic() - start_wall)
        if wait > 0:
            time.sleep(wait)
        bus.publish(rec.key, rec.message)
        count += 1
        if on_message is not None:
            on_message(rec)
    return count
