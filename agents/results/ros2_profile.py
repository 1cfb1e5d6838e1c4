"""The ``ros2`` profile of a recording: what ROS 2 tools read (``--profile ros2``).

An MCAP file of MCAP's ``ros2`` profile: ``ros2msg`` schemas and CDR messages of
standard ROS 2 types only, so that ROS 2's readers (rosbags and mcap-ros2-support,
which the tests read it with) open it with no package of ours:

- each agent's state as ``sensor_msgs/msg/JointState`` on
  ``/dilic/<experiment>/agent_<i>/joint_states``: ``header.stamp`` the recording's
  time of the state (the team's simulated time in a coordinator's recording: trial
  k's sample s at ((k - 1) S + s) dt), ``name`` the arm's joint names, ``position``
  q [rad], ``velocity`` q' [rad/s], ``effort`` the torque tau [N m] held over the
  sample before, up to this state (the trial file's tau of sample s - 1; empty at a
  trial's sample 0);
- every dilic message, a state too, as ``std_msgs/msg/String`` holding the JSON
  profile's payload, on its key as a ROS 2 name (``dilic/paper/agent/1/report`` ->
  ``/dilic/paper/agent_1/report``; the channel's metadata ``dilic.key`` keeps the
  key itself): the trial events, and what `dilic replay` publishes again exactly;
- with the experiment (a coordinator's recording), each trial's metrics.csv rows:
  ``std_msgs/msg/String`` on ``/dilic/<experiment>/metrics`` (JSON, one message per
  trial, the rows' list, nan as null) and each numeric column of agent i as
  ``std_msgs/msg/Float64`` on ``/dilic/<experiment>/agent_<i>/metrics/<column>``,
  at the trial's end.

The message definitions and the CDR come from rosbags (its typestore of ROS 2
Kilted's standard messages); the file is written with the ``mcap`` package as the
JSON profile is. rosbags is the ``ros2`` extra's; without it the profile says how
to install it.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import re

import numpy as np

from dilic.protocol.messages import AgentConfig, AgentReport, AgentState, Message

from ..config.experiment import Experiment
from ..core.arms import TWO_LINK_JOINTS
from ..errors import DilicError

log = logging.getLogger(__name__)

PROFILE = "ros2"
KEY_METADATA = "dilic.key"  # a String channel's dilic key (its topic is the key as a ROS 2 name)
JOINT_STATE, STRING, FLOAT64 = "sensor_msgs/msg/JointState", "std_msgs/msg/String", "std_msgs/msg/Float64"
METRIC_COLUMNS = ("samples", "trial_length", "gamma_l2", "gamma_rms", "gamma_mean", "gamma_max", "tau_l2")
MISSING_EXTRA = ("--profile ros2 needs the ros2 extra (rosbags): pip install 'dilic[ros2]' "
                 "(from a clone: make install)")


def typestore():
    """rosbags' typestore of ROS 2's standard messages; raises DilicError naming the fix without the extra."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError:
        raise DilicError(MISSING_EXTRA) from None
    return get_typestore(getattr(Stores, "ROS2_KILTED", Stores.LATEST))


_TOKEN = re.compile(r"[^A-Za-z0-9_]")


def _token(part: str) -> str:
    """A ROS 2 name token: letters, digits and _, not starting with a digit."""
    t = _TOKEN.sub("_", part) or "_"
    return "_" + t if t[0].isdigit() else t


@functools.lru_cache(maxsize=4096)  # a team has a few keys, each given once per message
def topic(key: str) -> str:
    """A dilic key as a ROS 2 topic name: ``dilic/paper/agent/1/state`` ->
    ``/dilic/paper/agent_1/state`` (a token may not start with a digit)."""
    parts, out, i = key.split("/"), [], 0
    while i < len(parts):
        if parts[i] == "agent" and i + 1 < len(parts) and parts[i + 1].isdigit():
            out.append(f"agent_{parts[i + 1]}")
            i += 2
        else:
            out.append(_token(parts[i]))
            i += 1
    return "/" + "/".join(out)


def joint_names(exp: Experiment, agent: int) -> list[str]:
    """Agent ``agent``'s joint names: the two-link arm's, or its URDF's joints in use."""
    arm = exp.arm_of(agent)
    if arm.model == "two_link":
        return list(TWO_LINK_JOINTS)
    if arm.joints:
        return list(arm.joints)
    from ..config import model_files
    from ..core.arms import UrdfModel

    return list(UrdfModel(model_files.read(arm.urdf, "arm.urdf"), None, base=arm.base, tip=arm.tip).joints)


def _slice_joint_names(cfg: AgentConfig) -> list[str]:
    """The joint names of an agent's configuration as it went on the wire (a plain `dilic record`)."""
    if cfg.arm.model == "two_link":
        return list(TWO_LINK_JOINTS)
    if cfg.arm.joints:
        return list(cfg.arm.joints)
    from ..core.arms import urdf_model

    return list(urdf_model(cfg.arm).joints)


def _plain(value):
    """JSON values with nan as null (strict JSON, as ROS 2 tools parse it)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


class McapSink:
    """Where the ros2 profile's messages go in a recording: ros2msg schemas, channels and
    CDR messages on an ``mcap.writer.Writer`` that was started with profile ``ros2``."""

    def __init__(self, writer) -> None:
        self.writer = writer
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}

    def write(self, store, ros_topic: str, msgtype: str, msg, time_ns: int, sequence: int,
              metadata: dict[str, str] | None = None) -> None:
        if msgtype not in self._schemas:
            text, _ = store.generate_msgdef(msgtype, ros_version=2)
            self._schemas[msgtype] = self.writer.register_schema(name=msgtype, encoding="ros2msg",
                                                                 data=text.encode())
        if ros_topic not in self._channels:
            self._channels[ros_topic] = self.writer.register_channel(
                topic=ros_topic, message_encoding="cdr", schema_id=self._schemas[msgtype], metadata=metadata or {})
        self.writer.add_message(channel_id=self._channels[ros_topic], log_time=time_ns, publish_time=time_ns,
                                data=bytes(store.serialize_cdr(msg, msgtype)), sequence=sequence)


class Ros2Channels:
    """The ros2 profile's messages of the dilic messages that come (:meth:`add`), into a
    ``sink``: a :class:`McapSink` (a recording) or a ROS 2 publisher set
    (``ros2_bridge.Publishers``: the team live in ROS 2 tools)."""

    def __init__(self, sink, experiment: Experiment | None) -> None:
        self.store, self.sink, self.exp = typestore(), sink, experiment
        self._names: dict[int, list[str]] = {}  # agent -> joint names
        self._reports: dict[int, dict[int, AgentReport]] = {}  # trial -> agent -> report, until all came
        self.extra = 0  # messages written besides the dilic ones (joint states, metrics)

    def _write(self, ros_topic: str, msgtype: str, msg, time_ns: int, sequence: int,
               metadata: dict[str, str] | None = None) -> None:
        self.sink.write(self.store, ros_topic, msgtype, msg, time_ns, sequence, metadata)

    def _string(self, text: str):
        return self.store.types[STRING](data=text)

    def add(self, key: str, msg: Message, payload: bytes, time_ns: int, sequence: int) -> None:
        """Write dilic message ``msg`` of ``key``: its JSON ``payload`` as a String, and what
        ROS 2 tools plot of it (a state's JointState, a trial's metrics once all reports came)."""
        self._write(topic(key), STRING, self._string(payload.decode()), time_ns, sequence, {KEY_METADATA: key})
        if isinstance(msg, AgentConfig):
            self._names.setdefault(msg.agent, _slice_joint_names(msg))
        elif isinstance(msg, AgentState):
            self._joint_state(key, msg, time_ns, sequence)
        elif isinstance(msg, AgentReport) and self.exp is not None:
            reports = self._reports.setdefault(msg.iteration, {})
            reports[msg.agent] = msg
            if len(reports) == len(self.exp.agents):
                self._metrics(msg.iteration, time_ns, sequence)

    def _joint_state(self, key: str, msg: AgentState, time_ns: int, sequence: int) -> None:
        t = self.store.types
        names = self._names.get(msg.agent)
        if names is None:
            names = joint_names(self.exp, msg.agent) if self.exp is not None else \
                [f"joint{j + 1}" for j in range(len(msg.q))]
            self._names[msg.agent] = names
        sec, nanosec = divmod(time_ns, 1_000_000_000)
        header = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                          frame_id="")
        js = t[JOINT_STATE](header=header, name=list(names), position=np.asarray(msg.q, dtype=np.float64),
                            velocity=np.asarray(msg.qd, dtype=np.float64), effort=np.asarray(msg.tau, dtype=np.float64))
        self._write(topic(key).rsplit("/", 1)[0] + "/joint_states", JOINT_STATE, js, time_ns, sequence)
        self.extra += 1

    def _metrics(self, k: int, time_ns: int, sequence: int) -> None:
        from .recording import trial_rows

        rows = trial_rows(self.exp, k, self._reports.pop(k))
        root = topic(f"dilic/{self.exp.name}")
        self._write(f"{root}/metrics", STRING,
                    self._string(json.dumps([{c: _plain(v) for c, v in r.items()} for r in rows])), time_ns, sequence)
        self.extra += 1
        for r in rows:
            for c in METRIC_COLUMNS:
                self._write(f"{root}/agent_{r['agent']}/metrics/{c}", FLOAT64,
                            self.store.types[FLOAT64](data=float(r[c])), time_ns, sequence)
                self.extra += 1

    def close(self, time_ns: int, sequence: int) -> None:
        """Metrics of the trials some agent never reported (lost): from the reports that came."""
        for k in sorted(self._reports):
            missing = sorted(set(a.id for a in self.exp.agents) - set(self._reports[k]))
            log.warning("trial %d: no report came from agent%s %s: its metrics are of the others only",
                        k, "s" if len(missing) > 1 else "", ", ".join(map(str, missing)))
            self._metrics(k, time_ns, sequence)


def payload_reader():
    """A function from a String channel's CDR bytes to its JSON text."""
    store = typestore()
    return lambda data: store.deserialize_cdr(data, STRING).data
