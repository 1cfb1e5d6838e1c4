"""Recording a team's bus traffic to MCAP, reading it back, replaying it.

A :class:`Recorder` is a subscriber of its own on ``dilic/<experiment>/**`` (never
an agent's control loop): every message it receives is written as JSON on one
MCAP channel per key, with one JSON schema per message kind, so that Foxglove
and PlotJuggler open the file. A recording made by the coordinator (``--record``
on ``dilic run`` and ``dilic coordinator``) also holds the experiment, in the
metadata record ``dilic.experiment``: its metrics can then be recomputed from the
recording alone (:func:`recorded_metrics`).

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
from dilic.protocol.messages import KINDS, PROTOCOL_VERSION, AgentReport, Message, validate

from ..config.experiment import Experiment, parse
from ..core.metrics import TrialResult, agent_result, reference_table
from ..errors import DilicError
from ..transport.bus import Bus

EXPERIMENT_METADATA = "dilic.experiment"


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


class Recorder:
    """Writes every message under ``dilic/<name>/`` that ``bus`` delivers to ``path``."""

    def __init__(self, path: str | Path, name: str, bus: Bus, experiment: Experiment | None = None) -> None:
        from mcap.writer import Writer

        self.path, self.messages = Path(path), 0
        try:
            self._file = open(self.path, "wb")
        except OSError as err:
            raise DilicError(f"--record {path}: cannot write it ({err.strerror})") from None
        self._writer = Writer(self._file)
        self._writer.start(profile="", library=f"dilic (protocol {PROTOCOL_VERSION})")
        if experiment is not None:
            self._writer.add_metadata(EXPERIMENT_METADATA, {"toml": experiment.to_toml(),
                                                            "protocol": str(PROTOCOL_VERSION)})
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._closed = False
        bus.subscribe(f"dilic/{name}/**", self._on_message)

    def _on_message(self, key: str, msg: Message) -> None:
        if self._closed:
            return
        kind = msg.kind
        if kind not in self._schemas:
            self._schemas[kind] = self._writer.register_schema(
                name=f"dilic.{kind}", encoding="jsonschema", data=json.dumps(schema_of(KINDS[kind])).encode())
        if key not in self._channels:
            self._channels[key] = self._writer.register_channel(topic=key, message_encoding="json",
                                                                schema_id=self._schemas[kind])
        now = time.time_ns()
        self._writer.add_message(channel_id=self._channels[key], log_time=now, publish_time=now,
                                 data=json.dumps(to_json(msg)).encode(), sequence=self.messages)
        self.messages += 1

    def until_quiet(self, bus: Bus, quiet: float = 1.0, limit: float = 10.0,
                    stop: threading.Event | None = None) -> None:
        """Let ``bus`` deliver until no message came for ``quiet`` s (or ``limit`` s
        passed, or ``stop`` is set). A recorder linked to each agent gets the
        coordinator's end on one link and the agents' last reports on theirs: sent
        before the end, they may arrive after it."""
        deadline, seen, last = time.monotonic() + limit, self.messages, time.monotonic()
        while not (stop is not None and stop.is_set()) and time.monotonic() < deadline \
                and time.monotonic() - last < quiet:
            bus.idle(min(0.05, quiet))
            if self.messages != seen:
                seen, last = self.messages, time.monotonic()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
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
        meta = [m for m in make_reader(f).iter_metadata() if m.name == EXPERIMENT_METADATA]
    import tomllib
    exp = parse(tomllib.loads(meta[0].metadata["toml"])) if meta else None

    def messages() -> Iterator[Recorded]:
        with open(path, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
                data = json.loads(message.data)
                yield Recorded(key=channel.topic, time_ns=message.log_time, message=validate(data["kind"], data))

    return exp, messages()


def recorded_metrics(path: str | Path, experiment: Experiment | None = None) -> list[dict]:
    """The metrics.csv rows of a recorded run, from its agents' reports: the
    coordinator's computation (section 8), on the recording alone when it holds its
    experiment (a coordinator's ``--record``), else on ``experiment``."""
    exp, msgs = read(path)
    exp = experiment or exp
    if exp is None:
        raise DilicError(f"{path} holds no experiment (it was recorded by `dilic record`): give its configuration")
    q0, q0d = reference_table(exp.reference, exp.samples, exp.dt)
    reports: dict[int, dict[int, AgentReport]] = {}
    for rec in msgs:
        if isinstance(rec.message, AgentReport):
            reports.setdefault(rec.message.iteration, {})[rec.message.agent] = rec.message
    rows = []
    for k in sorted(reports):
        lam = exp.gains_at(k).lam
        agents = {i: agent_result(rep, q0, q0d, exp.agent(i).offset, lam, exp.dt) for i, rep in reports[k].items()}
        any_rep = next(iter(agents.values())).report
        rows += TrialResult(iteration=k, samples=any_rep.samples, trial_length=any_rep.samples * exp.dt,
                            agents=agents, executed=any_rep.samples, status=any_rep.status).rows(exp.dt)
    return rows


def replay(path: str | Path, bus: Bus, speed: float = 1.0, on_message: Callable[[Recorded], None] | None = None) -> int:
    """Publish a recording's messages on ``bus`` with their original timing (``speed``
    times faster); returns how many were published."""
    _, msgs = read(path)
    start_wall, start_rec, count = time.monotonic(), None, 0
    for rec in msgs:
        start_rec = rec.time_ns if start_rec is None else start_rec
        wait = (rec.time_ns - start_rec) / 1e9 / speed - (time.monotonic() - start_wall)
        if wait > 0:
            time.sleep(wait)
        bus.publish(rec.key, rec.message)
        count += 1
        if on_message is not None:
            on_message(rec)
    return count
