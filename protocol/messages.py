"""Message schemas. Every message carries the protocol version ``v`` and its ``kind``.

Messages are slotted dataclasses with pydantic schemas: a service builds its own
messages directly (an :class:`AgentState` is made every sample, and a dataclass
costs a tenth of a pydantic model to build), and everything that arrives from a
wire is validated, strictly, by :func:`validate` (the codec calls it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BeforeValidator, ConfigDict, Field, TypeAdapter

from dilic.agents.core.signals import Signal

# 2: a trial ends in two steps (Halted, then TrialEnd), one length for the team;
# 3: a state carries the sender's gamma_hat, a neighbour slice says whether j is nearer a leader;
# 4: the arm of a slice is an ArmSlice (any model, its URDF and MJCF as text);
# 5: a trial's end is typed (Ending: kind, agent, sample, detail), not a status text;
# 6: a status carries the running trial's rms gamma_hat, a team status the last trials' errors;
# 7: paced trials (a trial start's Pace, a report's Timing, the deadline end) and the coordinator's clock;
# 8: a message larger than a chunk travels as Chunks (the low-latency transport does not fragment);
# 9: an ArmSlice names the base and tip links of an arm cut out of a larger URDF;
# 10: an ArmSlice carries the joints' armature (reflected motor inertia);
# 11: a trial start carries dt and the nominal trial's samples;
# 12: a trial start carries a fresh random nonce, and every message of that trial (state, halt, report,
#     stop, end) carries it: what another session sent before the start, or a recording replayed, is refused
# 13: an arm slice may name a robot behind ROS 2 (plant "ros2", ArmSlice.ros2); a state carries the torque
#     of the sample before (tau, for tools: ROS 2's JointState effort)
# 14: an agent's configuration carries start_line (theta's first samples continue the line after them)
# 15: an agent's configuration carries input_path (D from the inertia along its own path)
# 16: an agent's configuration carries loop_total (the loop-gain bound with the learning's gains in it)
# 17: an agent's configuration carries path_nominal (a leader's D along its nominal path)
# 18: an agent's configuration carries hold_hops (a far follower's first samples held after a trial)
PROTOCOL_VERSION = 18


def _finite_floats(v: Any) -> list[float]:
    if not isinstance(v, (list, tuple)):
        raise ValueError(f"expected a list of numbers, got {type(v).__name__}")
    out = []
    for x in v:
        if isinstance(x, bool) or not isinstance(x, (int, float)):
            raise ValueError(f"expected a number, got {type(x).__name__}")
        if not math.isfinite(x):
            raise ValueError(f"non-finite number {x}")
        out.append(float(x))
    return out


def _array(v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=np.float64)
    if not np.isfinite(a).all():
        raise ValueError("array holds a non-finite number (NaN or inf)")
    return a


FloatVec = Annotated[list[float], BeforeValidator(_finite_floats)]
Array = Annotated[np.ndarray, BeforeValidator(_array)]
Id = Annotated[int, Field(ge=1, strict=True)]  # strict: true or 1.0 is not an id
Count = Annotated[int, Field(ge=0, strict=True)]
Positive = Annotated[float, Field(gt=0)]
# A trial's nonce: drawn at random by the coordinator for each trial start (53 bits: exact in
# JSON and JavaScript); a message of the trial that does not carry it is not of this start.
Nonce = Annotated[int, Field(ge=0, lt=2**53, strict=True)]
NONCE_BITS = 53
# The refusal of a message of the running trial that does not carry its start's nonce: sent by
# a session that never saw this start (a second session of a member's credential, before the
# trial), or replayed from a recording of another run or attempt.
NOT_THIS_START = "{} not of this trial's start (its nonce: another session's, or a replay)"

_CONFIG = ConfigDict(extra="forbid", arbitrary_types_allowed=True, strict=False)
_message = dataclass(slots=True, kw_only=True)


@_message
class Ending:
    """Why a trial ended, or why an agent could not go on: its ``kind``, the agent and the
    sample where it started (when one did), and what happened. :attr:`text` is the
    status of metrics.csv: ``complete``, or ``<kind>: <detail>``."""

    __pydantic_config__ = _CONFIG
    kind: Literal["complete", "stopped", "lost", "timeout", "deadline", "safety stop", "diverged", "error"]
    detail: str = ""  # e.g. "agent 2, |q2'| = 10.42 rad/s above 10 at sample 2826"
    agent: Id | None = None  # the agent where the end started
    sample: Count | None = None  # the sample at which it started

    @property
    def text(self) -> str:
        return f"{self.kind}: {self.detail}" if self.detail else self.kind


@_message
class Bounds:
    """Saturation bounds of the learned profiles (the paper's P(.))."""

    __pydantic_config__ = _CONFIG
    alpha_min: Positive
    alpha_max: Positive
    theta: Positive
    sigma: Positive
    r: Positive


@_message
class QFilter:
    """The zero-phase low-pass of the profiles between trials."""

    __pydantic_config__ = _CONFIG
    f_q: float  # cut-off [Hz]; 0: off


@_message
class Ros2Slice:
    """plant = "ros2": the robot's namespace and topics (docs/plants.md)."""

    __pydantic_config__ = _CONFIG
    namespace: str  # "": none
    command: str  # std_msgs/Float64MultiArray: the torque [N m], in the arm's joint order
    state: str  # sensor_msgs/JointState: q [rad] and q' [rad/s], matched by joint name
    start: str  # sensor_msgs/JointState: each trial's start state, published by the agent
    timeout: float  # [s] for the robot's state after a command
    start_timeout: float  # [s] for the robot to reach the start
    start_tolerance: float  # [rad]
    reliability: Literal["reliable", "best_effort"]
    use_sim_time: bool


@_message
class ArmSlice:
    """An agent's arm: the controller's model and the plant, with the model files'
    text (an agent on another host needs no copy of them)."""

    __pydantic_config__ = _CONFIG
    model: Literal["two_link", "urdf"]
    plant: Literal["model", "mujoco", "adapter", "ros2"]
    q_min: FloatVec  # joint limits (n,) [rad]: beyond them, a safety stop
    q_max: FloatVec
    qd_max: FloatVec  # (n,) [rad/s]
    m: float = 1.0  # two_link parameters (ALGORITHM.md section 2)
    l: float = 1.0
    lc: float = 0.5
    I: float = 0.5
    g: float = 9.81
    urdf: str = ""  # urdf: the URDF file's text
    joints: list[str] | None = None  # urdf: the joints used, None for all
    base: str = ""  # urdf: the link the arm is mounted on ("": the file's root link)
    tip: str = ""  # urdf: the arm's last link ("": everything below base)
    friction: str = ""  # urdf: "ignore": the plant runs without the URDF's joint friction and damping
    armature: FloatVec = field(default_factory=list)  # urdf: each joint's reflected motor inertia (n,) [kg m^2]; []: none
    columns: list[int] = field(default_factory=list)  # urdf: the regressor's base-parameter columns
    column_scale: FloatVec = field(default_factory=list)  # urdf:: the law's regressor is Psi[:, columns] / column_scale
    mjcf: str = ""  # mujoco: the MJCF file's text
    adapter: str = ""  # adapter: "module:factory", imported on the agent's host
    ros2: Ros2Slice | None = None  # ros2: where the robot is


@_message
class NeighbourSlice:
    """What an agent knows of one neighbour."""

    __pydantic_config__ = _CONFIG
    id: Id  # neighbour j
    weight: Positive  # a_ij
    eps: FloatVec  # eps_ij = eps_i0 - eps_j0 (n,) [rad]
    nearer: bool = False  # j is one hop nearer a leader than i: i's gamma_hat is made from j's


@_message
class LeaderSlice:
    """What a leader, and only a leader, knows: the reference and its own offset."""

    __pydantic_config__ = _CONFIG
    weight: Positive  # l_i
    eps: FloatVec  # eps_i0 (n,) [rad]
    reference: Signal  # q_0(t) [rad]


@_message
class AgentConfig:
    """One agent's slice of the experiment: its plant, its neighbours, its law."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["agent_config"] = "agent_config"
    experiment: str
    run: str  # this run's identity: an agent resumes a checkpoint only of the same run
    agent: Id
    dt: Positive  # sample time [s]
    samples: Id  # S, samples of the nominal trial
    arm: ArmSlice  # the controller's model of its arm, and the plant
    initial_q: FloatVec  # the plant's start pose q_i(0) (n,) [rad] (assumption A3)
    initial_qd: FloatVec  # the plant's start velocity (n,) [rad/s]
    interaction_force: Signal  # tau_e,i(t) [N m], measured by the controller
    disturbance: Signal  # d_i(t) [N m], the plant's only; the controller never reads it
    neighbours: list[NeighbourSlice]
    leader: LeaderSlice | None  # None for a follower
    eta_alpha: float
    eta_theta: float
    eta_sigma: float
    eta_r: float
    normalise: bool = False  # the law uses delta_i / (d_i + l_i) (from the agent's own weights)
    loop_gain: float = 0.0  # bound on alpha (P c_i (d_i + l_i) + Lambda) dt per sample; 0: none
    # bound on alpha (P c_i (d_i + l_i) + Lambda + eta_sigma + eta_r) dt per sample (eta_r for
    # a follower only): gains.loop_total over the arm's lambda_i, from the coordinator; 0: none
    loop_total: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0
    revert: bool = False  # after a trial that ended on a safety stop or divergence, keep the profiles before it
    estimate: bool = False  # learn from gamma_hat (the agent's estimate of its gamma_i) instead of c_i delta_i
    hold_start: bool = False  # after a trial, the profiles at sample 0 take the values at sample 1
    start_line: Annotated[float, Field(ge=0, allow_inf_nan=False)] = 0.0  # [s] after a trial, theta of the samples before it continues the line of the two after; 0: off
    # after a trial, the profiles of the samples before this one take its values: a
    # follower's hops from a leader, where they are more than gains.hold_hops; 0: off
    hold_hops: Annotated[int, Field(ge=0)] = 0
    extend: bool = False  # after a trial longer than any before, the samples beyond it take its last sample's profiles
    theta0: FloatVec | None = None  # theta_hat before the first trial at every sample (None: zeros)
    input_scale: FloatVec | None = None  # D (n,): the law's torque is D times the paper's; None: 1
    input_matrix: list[FloatVec] | None = None  # a full D (n, n) (input_scale then holds its diagonal)
    # D along the path (D from the inertia only): at each sample M(q), or its diagonal, at the
    # agent's own pose there in the last trial that reached it (taken every 10 ms); the
    # start pose's D above where none did
    input_path: bool = False
    # with input_path, the path is the agent's nominal one, q_0(t) + eps_i0 (a leader's,
    # from its reference: the pose at every sample from trial 1 on), not its measured q
    path_nominal: bool = False
    bounds: Bounds
    q_filter: QFilter


@_message
class Pace:
    """A trial paced by the wall clock: sample s is computed at t0 + s period."""

    __pydantic_config__ = _CONFIG
    t0: Positive  # the time of sample 0 on the coordinator's clock (Unix time) [s]
    period: Positive  # [s]
    hold: Id  # periods an agent waits for a neighbour's late state before it ends the trial (deadline)


@_message
class Timing:
    """How a paced trial kept its periods, at one agent."""

    __pydantic_config__ = _CONFIG
    periods: Count  # samples computed
    missed: Count  # periods missed: a sample computed L after its period ended counts ceil(L / period)
    late_p50: float  # lateness of a sample: from its time to its state sent (or its last step done) [s]
    late_p99: float
    late_max: float
    clock_offset: float | None = None  # this agent's clock minus the coordinator's, as it measured it [s]


@_message
class TrialStart:
    """Start trial ``iteration`` with this iteration's impedance and gain."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["trial_start"] = "trial_start"
    experiment: str
    iteration: Id  # k, from 1
    nonce: Nonce  # this start's: every state, halt, report, stop and end of the trial carries it
    samples: Id  # S_k, samples to run
    dt: float  # [s] the run's sample time, and its nominal trial's samples S: with them a
    nominal: Id  # subscriber (dilic record) puts sample s of trial k at ((k - 1) S + s) dt
    M_d: FloatVec  # (n,) diagonals of this iteration's impedance
    C_d: FloatVec
    K_d: FloatVec
    P: FloatVec  # (n,) diagonal of this iteration's P
    pace: Pace | None = None  # None: as fast as the team can (lock-step only)


@_message
class TrialStop:
    """Stop stepping the running trial: at once, or once ``at_sample`` samples are done
    (an agent behind goes on up to there, so that the team can end on one sample)."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["trial_stop"] = "trial_stop"
    experiment: str
    iteration: Id
    nonce: Nonce  # the trial start's
    reason: str  # why, e.g. "stop requested"
    at_sample: Count | None = None  # samples to complete before halting; None: halt now


@_message
class Halted:
    """An agent stopped stepping a trial and waits for its :class:`TrialEnd`."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["halted"] = "halted"
    experiment: str
    iteration: Id
    nonce: Nonce  # the trial start's
    agent: Id
    samples: Count  # samples it completed (profiles learned, states published)
    cause: Ending | None  # why it could not go on (a breach, a timeout, ...); None if it reached its end or was stopped
    heard: list[list[int]]  # [neighbour, last sample of its state received] (how far a lost one got)


@_message
class TrialEnd:
    """The team's trial ends after ``samples`` samples, the last that every agent completed:
    each agent keeps its learning up to there and reports."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["trial_end"] = "trial_end"
    experiment: str
    iteration: Id
    nonce: Nonce  # the trial start's
    samples: Count  # S_k of the team
    status: Ending  # complete, or the cause and the agent where it started


@_message
class AgentState:
    """An agent's state at one sample, before that sample's step."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["state"] = "state"
    experiment: str
    iteration: Id
    nonce: Nonce  # the trial start's
    sample: Count
    agent: Id
    q: FloatVec  # (n,) [rad]
    qd: FloatVec  # (n,) [rad/s]
    tau_l: FloatVec  # (n,) filter state [rad/s]: gamma = e' + Lambda e + tau_l
    gamma_hat: FloatVec  # (n,) the sender's estimate of its impedance error at the previous sample [rad/s]
    # (n,) the torque [N m] of the previous sample, held over [t_{s-1}, t_s) and so the effort
    # at this state; [] at sample 0. For tools (ROS 2's JointState effort): the law reads none.
    tau: FloatVec = field(default_factory=list)


@_message
class AgentReport:
    """What an agent ran in one trial: its trajectory and its learned profiles."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["report"] = "report"
    experiment: str
    iteration: Id
    nonce: Nonce  # the trial start's
    agent: Id
    samples: Count  # S_k of the team (the TrialEnd's)
    status: Ending  # complete, or why the trial ended early (the TrialEnd's)
    base: Count  # the trial whose learned profiles this one started from: k - 1 unless they were lost
    q: Array  # (S_k, n) q(t_s) before each step [rad]
    qd: Array  # (S_k, n) [rad/s]
    tau_l: Array  # (S_k, n) filter state [rad/s]
    tau: Array  # (S_k, n) applied torque [N m]
    delta: Array  # (S_k, n) neighbourhood error [rad/s]
    alpha: Array  # (S,) learned profiles after this iteration (filtered)
    theta: Array  # (S, p)
    sigma: Array  # (S, n)
    r: Array  # (S, n)
    timing: Timing | None = None  # of a paced trial


@_message
class Hello:
    """Sent by an agent before the first trial, until it has heard every neighbour
    and every neighbour has heard it (so no state is put before its subscriber is known)."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["hello"] = "hello"
    experiment: str
    agent: Id
    heard: list[int]  # neighbours heard so far


@_message
class StopRequest:
    """Asks the coordinator to end the running trial early (``dilic stop``)."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["stop_request"] = "stop_request"
    experiment: str
    reason: str
    at_sample: Count | None = None  # end the trial after this many samples; None: at once


@_message
class ClockReading:
    """The coordinator's clock (Unix time), asked by an agent to measure its offset."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["clock"] = "clock"
    experiment: str
    time: float = 0.0  # [s]; 0 in the question


@_message
class End:
    """The experiment is over: agents may exit."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["end"] = "end"
    experiment: str
    reason: str


@_message
class Chunk:
    """One part of a message too large for one transport batch: the message's bytes,
    split into ``count`` parts sent in order on the message's own key (codec.chunks);
    the receiver joins them (codec.Reassembler) and decodes the whole."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["chunk"] = "chunk"
    id: Count  # the message's number, from its sender: the parts of one message share it
    index: Count  # this part's place, from 0
    count: Annotated[int, Field(ge=2, strict=True)]  # parts of the message
    data: Annotated[bytes, Field(strict=True)]


@_message
class Status:
    """An agent's answer to ``dilic status``."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["status"] = "status"
    experiment: str
    agent: Id
    iteration: Count  # the running (or last finished) trial, 0 before the first
    sample: Count  # the next sample to step in the running trial
    running: bool
    refused: Count  # messages refused so far
    gamma_hat_rms: float = 0.0  # rms |gamma_hat| over the running (or last) trial's samples so far [rad/s]


@_message
class TrialLine:
    """One recorded trial, as a live view shows it."""

    __pydantic_config__ = _CONFIG
    iteration: Id
    samples: Count  # S_k executed
    status: str  # metrics.csv's status
    gamma_rms: list[float]  # per agent, in the order of TeamStatus.ids (nan: no complete samples)


@_message
class TeamStatus:
    """The coordinator's answer to ``dilic status``: who is alive and where each agent is."""

    __pydantic_config__ = _CONFIG
    v: int = PROTOCOL_VERSION
    kind: Literal["team_status"] = "team_status"
    experiment: str
    iteration: Count  # the trial the coordinator runs (0 before the first)
    iterations: Count  # of the experiment
    alive: list[int]  # agents whose presence token is up
    agents: list[Status]  # the latest status each agent sent
    ids: list[int] = field(default_factory=list)  # the team's agents
    history: list[TrialLine] = field(default_factory=list)  # the last trials recorded, oldest first


Message = (AgentConfig | TrialStart | TrialStop | Halted | TrialEnd | AgentState | AgentReport | Hello | StopRequest
           | ClockReading | End | Chunk | Status | TeamStatus)
KINDS: dict[str, type] = {
    cls.__dataclass_fields__["kind"].default: cls
    for cls in (AgentConfig, TrialStart, TrialStop, Halted, TrialEnd, AgentState, AgentReport, Hello, StopRequest,
                ClockReading, End, Chunk, Status, TeamStatus)
}
_ADAPTERS = {kind: TypeAdapter(cls) for kind, cls in KINDS.items()}


def validate(kind: str, data: dict[str, Any]) -> Message:
    """A message of ``kind`` from decoded wire data; raises pydantic's ValidationError."""
    return _ADAPTERS[kind].validate_python(data)
