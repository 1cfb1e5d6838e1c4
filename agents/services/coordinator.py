"""The coordinator: serves each agent its slice, draws T_k, starts and stops trials,
collects the agents' reports and computes the metrics (it alone knows q_0 and
every eps_i0)."""

from __future__ import annotations

import dataclasses
import hashlib
import logging
import math
import secrets
from collections import Counter
from collections.abc import Callable

import numpy as np
import scipy.linalg

from dilic.protocol import keys
from dilic.protocol.messages import (
    NONCE_BITS, NOT_THIS_START, AgentConfig, AgentReport, ArmSlice, Bounds, End, Ending, Halted, LeaderSlice, Message,
    NeighbourSlice, Pace, QFilter, Ros2Slice, TrialEnd, TrialStart, TrialStop,
)

from ..config import model_files
from ..config.experiment import Arm, Experiment
from ..core import arms, ends
from ..core.metrics import TrialResult, agent_result, reference_table
from ..core.trial_length import draw_length, samples_of
from ..errors import ConfigError
from ..transport.bus import Bus

log = logging.getLogger(__name__)


def config_run_id(exp: Experiment) -> str:
    """A run identity that depends only on the experiment (the in-process simulation:
    the same configuration gives the same bytes everywhere, checkpoints included)."""
    return "sim-" + hashlib.sha256(exp.to_toml().encode()).hexdigest()[:16]


def _first(causes: list[tuple[int, int, Ending]]) -> tuple[int, int, Ending]:
    """The cause that ended a trial: the earliest sample, then the lowest agent id (0:
    the coordinator's own), then the text (the same choice in every transport)."""
    return min(causes, key=lambda c: (c[0], c[1], c[2].text))


def arm_slice(arm: Arm) -> ArmSlice:
    """What an agent needs of its arm: the model files as text, and for a URDF arm
    the regressor's base-parameter columns chosen here (every agent then learns the
    same theta, whatever its linear algebra library would pick)."""
    urdf, columns = "", []
    if arm.model == "urdf":
        urdf = model_files.read(arm.urdf, "arm.urdf")
        columns = [int(c) for c in arms.UrdfModel(urdf, tuple(arm.joints) if arm.joints else None, base=arm.base,
                                                  tip=arm.tip).columns]
    two_link = {f: getattr(arm, f) for f in ("m", "l", "lc", "I", "g")} if arm.model == "two_link" else {}
    return ArmSlice(
        model=arm.model, plant=arm.plant, q_min=arm.q_min, q_max=arm.q_max, qd_max=arm.qd_max,
        **two_link, urdf=urdf, joints=arm.joints, base=arm.base or "", tip=arm.tip or "",
        friction=arm.friction or "", armature=arm.armature or [], columns=columns,
        mjcf=model_files.read(arm.mjcf, "arm.mjcf") if arm.plant == "mujoco" else "", adapter=arm.adapter or "",
        ros2=Ros2Slice(**arm.ros2.model_dump()) if arm.ros2 is not None else None,
    )


INERTIA_STEP = 0.01  # [s] between the poses of an agent's nominal path where lambda_i is taken


def nominal_poses(exp: Experiment, offset: list[float]):
    """An agent's nominal path q_0(t) + eps_i0, t = 0, 10 ms, ... up to T (lists)."""
    for t in np.arange(0.0, exp.T + 1e-12, INERTIA_STEP):
        yield [a + b for a, b in zip(exp.reference.value(float(t), 0), offset)]


def inertia_ratio(exp: Experiment, arm: ArmSlice, model, offset: list[float], D) -> float:
    """lambda_i (gains.loop_inertia): the largest eigenvalue of M(q)^-1 D over the agent's
    nominal path q_0(t) + eps_i0, t = 0, 10 ms, ..., T, and at least 1."""
    D = np.asarray(D, dtype=np.float64)
    worst = 1.0
    for q in nominal_poses(exp, offset):
        M = model.inertia_array(q) if model is not None else np.asarray(arms.inertia_matrix(arm, q), dtype=np.float64)
        worst = max(worst, float(scipy.linalg.eigh(D, M, eigvals_only=True, check_finite=False)[-1]))
    return worst


def input_scale(exp: Experiment, model: str) -> str | list[float]:
    """gains.input_scale of an agent whose arm is of ``model``: as given, else "full"
    for a URDF arm and "unit" for the two-link arm."""
    if exp.gains.input_scale is not None:
        return exp.gains.input_scale
    return "full" if model == "urdf" else "unit"


def depth_cap(exp: Experiment, i: int, loop_gain: float) -> float | None:
    """gains.depth_ref: depth_rate dt, agent i's loop_gain in a graph deeper than
    depth_ref hops from a leader, where it is below ``loop_gain`` and agent i's input
    scale is not from its inertia (with D = M the arm's gain is the law's already, and a
    UR5 line of 12 learned worse under the cap); else None."""
    cap = exp.gains.depth_rate * exp.dt
    deep = 0 < exp.gains.depth_ref < max(exp.graph.hops().values())
    unit = input_scale(exp, exp.arm_of(i).model) not in ("full", "inertia")
    return cap if deep and unit and cap < loop_gain else None


def arm_loop(exp: Experiment, i: int, arm: ArmSlice, offset: list[float], model=None) -> tuple[float, float] | None:
    """gains.loop_arm: (X_i, K_i) of agent i, where the bound acts.

    X_i is the largest gain from e to the arm's next velocity per unit alpha dt, over
    the agent's nominal path q_0(t) + eps_i0 (every 10 ms): the largest eigenvalue of
    M(q)^-1 S(q) with

        S(q) = s_i D + w eta_theta Psi(q, 0) Psi(q, 0)^T D^-1
        s_i  = max_j (P_j (c_i (d_i + l_i) + c_i d_i) + Lambda_j) + w (eta_sigma + eta_r)

    the feedback's own and its neighbours' share (they may answer in the opposite
    direction), the learning's feedthrough (sigma, r and theta learn from this sample's
    e; a leader's eta_sigma is its own, eta_sigma + leader_sigma_r eta_r),
    w = 1 for a leader (e = gamma_i, no eta_r) and 2 for a follower (e carries its
    neighbours' gamma too). P and Lambda are the first trial's. D is the law's input
    scale at that pose (along the path where `input_path` moves it, else the start
    pose's), Psi the regressor in the law's units (a URDF arm's divided by its column
    scales: ``arm.column_scale`` is set). For the two-link arm with D = 1, S is symmetric
    and X_i is scipy's eigh(S, M). K_i = max_j (P_j c_i (d_i + l_i) + Lambda_j), the gain
    loop_gain bounds. None where the bound is off, or (``loop_arm_all`` false) for an
    agent other than a two-link one whose D is 1. ``model``: a URDF arm's UrdfModel,
    built here if not given."""
    g = exp.gains
    scale = input_scale(exp, arm.model)
    unit_two_link = arm.model == "two_link" and scale == "unit"
    if not g.loop_arm > 0 or not (unit_two_link or g.loop_arm_all):
        return None
    from ..core import impedance, kernels

    lam = impedance.split(*exp.impedance.at(1)).lam
    P = g.P_at(1, exp.n, exp.dt)
    rates = agent_rates(exp, i)  # a leader's eta_sigma with leader_sigma_r
    leader = i in exp.graph.leaders
    d = sum(w for _, w in exp.graph.neighbours(i))
    c = 1.0 / (d + leader) if g.normalise else 1.0
    if g.estimate:
        w = 1.0 if leader else 2.0
    else:  # e = c_i delta_i: its own and its neighbours' share, as the feedback's
        w = c * (d + leader) + c * d
    K = max(p * c * (d + leader) + la for p, la in zip(P, lam))
    own = max(p * (c * (d + leader) + c * d) + la for p, la in zip(P, lam))
    own += w * (rates["eta_sigma"] + (0.0 if leader else rates["eta_r"]))
    X = 0.0
    if unit_two_link:
        Psi, zero = np.zeros((2, 3)), np.zeros(2)
        for q in nominal_poses(exp, offset):
            kernels.two_link_regressor(arm.g, np.array(q), zero, Psi)
            S = own * np.eye(2) + w * rates["eta_theta"] * (Psi @ Psi.T)
            M = np.asarray(arms.inertia_matrix(arm, q), dtype=np.float64)
            X = max(X, float(scipy.linalg.eigh(S, M, eigvals_only=True, check_finite=False)[-1]))
        return X, K
    n = len(offset)
    if arm.model == "urdf":
        model = model if model is not None else arms.urdf_model(arm)
        # the model divides by its own scales: the law's columns are divided by the slice's
        rescale = model.scale / np.asarray(arm.column_scale, dtype=np.float64)

        def regressor(q, Psi):
            model.regressor(q, np.zeros(n), Psi)
            Psi *= rescale
    else:
        def regressor(q, Psi):
            kernels.two_link_regressor(arm.g, q, np.zeros(n), Psi)
    inertia = arms.inertia_function(arm, model)
    p = arms.params(arm)
    from_inertia = scale in ("full", "inertia")
    path = from_inertia and (g.input_path == "own" or (g.input_path == "leaders" and leader))

    def law_D(q):
        if not from_inertia:
            return np.eye(n) if scale == "unit" else np.diag(np.asarray(scale, dtype=np.float64))
        M = inertia(q)
        return M if scale == "full" else np.diag(np.diag(M))

    D0 = law_D(np.add(exp.reference.value(0.0, 0), offset))  # the start pose's
    Psi = np.zeros((n, p))
    for q in nominal_poses(exp, offset):
        q = np.asarray(q, dtype=np.float64)
        D = law_D(q) if path else D0
        regressor(q, Psi)
        S = own * D + w * rates["eta_theta"] * (Psi @ Psi.T) @ np.linalg.inv(D)
        X = max(X, float(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(inertia(q), S))))))
    return X, K


def arm_cap(exp: Experiment, i: int, arm: ArmSlice, offset: list[float], loop_gain: float,
            model=None) -> float | None:
    """The loop_gain that keeps agent i's fastest loop at most gains.loop_arm per sample,
    alpha_max dt X_i <= loop_arm, that is loop_gain <= loop_arm K_i / X_i, where it is
    below ``loop_gain``; else None."""
    if not loop_gain > 0:
        return None
    xk = arm_loop(exp, i, arm, offset, model)
    if xk is None:
        return None
    cap = exp.gains.loop_arm * xk[1] / xk[0]
    return cap if cap < loop_gain else None


@dataclasses.dataclass(frozen=True)
class LoopBounds:
    """Agent i's loop_gain and loop_total after the bounds that lower them, in the order
    they act: the arm's inertia along its path (lambda_i), a deep graph (depth_cap), the
    fastest loop through the arm (arm_cap). ``depth`` and ``arm`` are the loop_gain each of the
    last two set, where it acted (None where not); ``before_arm`` the loop_gain the arm
    bound started from."""

    loop_gain: float
    loop_total: float
    depth: float | None = None
    arm: float | None = None
    before_arm: float = 0.0


def loop_bounds(exp: Experiment, i: int, arm: ArmSlice, model, D) -> LoopBounds:
    """Agent i's bounds on alpha (ALGORITHM.md 6b). ``D`` is its input scale where it is
    from the inertia (the full matrix, or the diagonal's), else None; ``model`` its URDF
    model (None for the two-link arm)."""
    offset = exp.agent(i).offset
    loop_gain, loop_total = exp.gains.loop_gain, exp.gains.loop_total
    if D is not None and ((exp.gains.loop_inertia and loop_gain > 0) or loop_total > 0):
        ratio = inertia_ratio(exp, arm, model, offset, D)
        if exp.gains.loop_inertia:
            loop_gain /= ratio
        loop_total /= ratio  # the arm's own gain along its path is in this bound always
    depth = depth_cap(exp, i, loop_gain)
    if depth is not None:  # a deep graph: a loop rate of depth_rate at most
        loop_total *= depth / loop_gain
        loop_gain = depth
    before = loop_gain
    light = arm_cap(exp, i, arm, offset, loop_gain, model)
    if light is not None:  # a light arm, or one that gravity loads: its fastest loop within loop_arm
        loop_total *= light / loop_gain
        loop_gain = light
    return LoopBounds(loop_gain, loop_total, depth, light, before)


def agent_input(exp: Experiment, i: int):
    """Agent i's arm slice (a URDF arm's with its column scales), URDF model (None for
    the two-link arm) and input scale: (arm, model, scale, matrix, D). Where D is from
    the inertia, scale is its diagonal (a list), matrix the full D ("full", else None)
    and D the matrix the bounds see (the full D or the diagonal's); else D is None and
    scale as given."""
    spec = exp.agent(i)
    arm = arm_slice(exp.arm_of(i))
    start = [a + b for a, b in zip(exp.reference.value(0.0, 0), spec.offset)]
    scale = input_scale(exp, arm.model)
    # a URDF arm's model, built once: the slice has no column scales yet (they depend on D)
    model = arms.urdf_model(arm) if arm.model == "urdf" else None
    matrix, from_inertia = None, scale in ("full", "inertia")
    if from_inertia:
        M = model.inertia_matrix(start) if model is not None else arms.inertia_matrix(arm, start)
        matrix = M if scale == "full" else None
        scale = [row[j] for j, row in enumerate(M)]
    D = (matrix if matrix is not None else np.diag(scale)) if from_inertia else None
    if model is not None:
        arm.column_scale = model.column_scale(
            matrix if matrix is not None else [1.0] * len(start) if scale == "unit" else scale)
    return arm, model, scale, matrix, D


def agent_bounds(exp: Experiment, i: int) -> LoopBounds:
    """Agent i's bounds on alpha, as its slice gets them (for `dilic config check`)."""
    arm, model, _, _, D = agent_input(exp, i)
    return loop_bounds(exp, i, arm, model, D)


def agent_rates(exp: Experiment, i: int) -> dict[str, float]:
    """Agent i's learning rates at the experiment's dt (``Gains.rates_at``); a leader's
    eta_sigma is eta_sigma + gains.leader_sigma_r eta_r (1: a follower's rate for its
    per-sample torque, its sigma and r together; 0: eta_sigma)."""
    rates = exp.gains.rates_at(exp.dt)
    share = exp.gains.leader_sigma_r
    if share > 0 and i in exp.graph.leaders:
        rates = dict(rates, eta_sigma=rates["eta_sigma"] + share * rates["eta_r"])
    return rates


def hold_hops(exp: Experiment) -> dict[int, int]:
    """Each agent's ``hold_hops`` (gains.hold_hops): its hops from a leader where they are
    more than the setting, else 0 (a nearer follower, a leader at 0 hops, or the setting 0)."""
    setting = exp.gains.hold_hops
    return {i: h if 0 < setting < h else 0 for i, h in exp.graph.hops().items()}


def agent_slice(exp: Experiment, i: int, run: str = "") -> AgentConfig:
    """What agent i may know: its plant, its neighbours with eps_ij, and (a leader
    only) the reference and eps_i0."""
    spec = exp.agent(i)
    graph = exp.graph
    eps = {a.id: a.offset for a in exp.agents}
    q0d = exp.reference.value(0.0, 1)
    hops = graph.hops()
    leader = None
    if i in graph.leaders:
        leader = LeaderSlice(weight=1.0, eps=spec.offset, reference=exp.reference)
    arm, model, scale, matrix, D = agent_input(exp, i)
    from_inertia = D is not None
    start = [a + b for a, b in zip(exp.reference.value(0.0, 0), spec.offset)]
    # D along a path: "own", the agent's measured poses (its start pose in trial 1);
    # "leaders", a leader's nominal path, a follower's start pose throughout
    mode = exp.gains.input_path
    path = from_inertia and (mode == "own" or (mode == "leaders" and leader is not None))
    bounds = loop_bounds(exp, i, arm, model, D)
    loop_gain, loop_total = bounds.loop_gain, bounds.loop_total
    theta0 = None
    if model is not None:
        if exp.gains.theta0 == "model":  # the model's theta in the law's units: times the column scales
            theta0 = [float(x) for x in model.theta * np.array(arm.column_scale, dtype=np.float64)]
            k = int(np.argmax(np.abs(theta0)))
            if abs(theta0[k]) > exp.bounds.theta:
                # the law's first update would clip the prior to the bound: the first trial
                # would start from some other theta than the URDF's, and nothing would say so
                raise ConfigError(
                    f"agent {i}: gains.theta0 = \"model\": the URDF's theta reaches {theta0[k]:.4g} (column {k + 1} "
                    f"of {len(theta0)}, in the law's units), beyond bounds.theta = {exp.bounds.theta:g}, which "
                    f"would clip it at the first sample; set bounds.theta to at least {math.ceil(abs(theta0[k]))}, "
                    f"or theta0 = \"zero\"")
    return AgentConfig(
        experiment=exp.name, run=run, agent=i, dt=exp.dt, samples=exp.samples, arm=arm,
        # The plant starts aligned (A3): the robot is placed at q_0(0) + eps_i0. This is
        # the plant's initial condition; the controller never reads it.
        initial_q=start, initial_qd=q0d,
        interaction_force=spec.interaction_force or exp.interaction_force,
        disturbance=spec.disturbance or exp.disturbance,
        neighbours=[
            NeighbourSlice(id=j, weight=w, eps=[a - b for a, b in zip(eps[i], eps[j])], nearer=hops[j] < hops[i])
            for j, w in graph.neighbours(i)
        ],
        leader=leader,
        **agent_rates(exp, i), normalise=exp.gains.normalise,
        loop_gain=loop_gain, loop_total=loop_total, revert=exp.gains.revert, estimate=exp.gains.estimate,
        hold_start=exp.gains.hold_start, start_line=exp.gains.start_line, extend=exp.gains.extend,
        hold_hops=hold_hops(exp)[i],
        input_scale=None if scale == "unit" else scale, input_matrix=matrix, input_path=path,
        path_nominal=path and mode == "leaders",
        theta0=theta0,
        bounds=Bounds(**exp.bounds.model_dump()), q_filter=QFilter(f_q=exp.q_filter.f_q),
    )


def check_slices(exp: Experiment) -> None:
    """Build every agent's slice once, so that what only a slice can check (a URDF
    prior beyond the theta bound) is refused before a run starts: raises ConfigError."""
    for a in exp.agents:
        agent_slice(exp, a.id)


class Coordinator:
    """Drives the experiment over a bus; call :meth:`serve`, then :meth:`start` per trial."""

    def __init__(self, *, experiment: Experiment, bus: Bus, run: str = "", failures: int = 0) -> None:
        """``failures``: trials of this run already ended on a safety stop or divergence
        (a resumed run's); each multiplies P of the later trials by gains.backoff."""
        self.exp, self.bus, self.run = experiment, bus, run
        self.failures = failures
        self.ids = [a.id for a in experiment.agents]
        self._q0, self._q0d = reference_table(experiment.reference, experiment.samples, experiment.dt)
        self._reports: dict[int, AgentReport] = {}
        self._halts: dict[int, Halted] = {}
        self._lost: dict[int, str] = {}  # agents gone during the running trial, and why
        self._causes: list[tuple[int, int, Ending]] = []  # (samples, agent or 0, why) of early ends
        self._target: int | None = None  # the sample the team was last told to halt at
        self._stopped = False
        self._end: TrialEnd | None = None
        self._running: TrialStart | None = None
        self._length = 0.0
        self.configured: set[int] = set()  # agents that asked for their slice
        self.slices = {i: agent_slice(experiment, i, run=run) for i in self.ids}  # served by serve()
        self.refused: Counter[str] = Counter()  # members' messages refused, by reason
        self.stale = 0  # halts and reports of a trial no longer running (expected after an early end)
        self.repeats = 0  # reports an agent sent again while no trial started (the first one stands)
        self._p = {i: arms.params(c.arm) for i, c in self.slices.items()}  # p, theta's length, per agent
        self._neighbours = {i: {j for j, _ in experiment.graph.neighbours(i)} for i in self.ids}
        bus.subscribe(keys.agents_halted(experiment.name), self._on_halted)
        bus.subscribe(keys.agent_reports(experiment.name), self._on_report, limit=self.report_limit())

    def report_limit(self) -> int:
        """The largest report a member can send [bytes]: a whole trial's trajectory, its
        profiles of every sample, and room for the status and the timing."""
        S, n, p = self.exp.samples, self.exp.n, max(self._p.values())
        return 8 * S * (5 * n + 1 + p + 2 * n) + 64 * 1024

    def refuse(self, reason: str) -> None:
        """Count a member's message that is not what this coordinator expects, and drop it
        (logged the first time each reason is seen)."""
        if not self.refused[reason]:
            log.warning("refused a message (%s); counting further ones", reason)
        self.refused[reason] += 1

    def models(self) -> dict[int, dict]:
        """What each URDF agent's theta means (results/arms/agent-I.json): its joints, the
        base-parameter columns of Pinocchio's regressor and their scales (theta_k
        multiplies column columns[k] / column_scale[k]), the input scale D and the
        URDF's own value of theta in those units."""
        out = {}
        for i, c in self.slices.items():
            if c.arm.model == "urdf":
                model = arms.urdf_model(c.arm)
                out[i] = {"agent": i, "joints": list(model.joints), "base": c.arm.base, "tip": c.arm.tip,
                          "columns": [int(x) for x in c.arm.columns], "column_scale": list(c.arm.column_scale),
                          "input_scale": list(c.input_scale) if c.input_scale is not None else [1.0] * model.n,
                          "theta_model": [float(x) for x in model.theta]}
        return out

    def serve(self, busy: Callable[[int], bool] = lambda i: False) -> None:
        """Answer every agent's request for its configuration slice; an id for which
        ``busy(id)`` holds (a process with that id is alive) is told to go away."""
        slices = self.slices

        def respond(key: str, payload: Message | None) -> Message | None:
            i = keys.agent_id(key)
            if i in slices and busy(i):
                return End(experiment=self.exp.name, reason=(
                    f"agent {i} of experiment '{self.exp.name}' is already running (its presence token is alive); "
                    "stop that process first, or give this one another --id"))
            if i in slices:
                self.configured.add(i)
            return slices.get(i)

        self.bus.serve(keys.agent_config(self.exp.name, "*"), respond)

    def draw(self, k: int) -> tuple[float, int]:
        """(T_k, S_k) of iteration k."""
        e = self.exp
        T_k = draw_length(e.trial_length, T=e.T, seed=e.seed, iteration=k)
        S_k = samples_of(T_k, e.dt, e.samples)
        return S_k * e.dt, S_k

    def P_at(self, k: int) -> list[float]:
        """This run's P at iteration k: the schedule, backed off once per failed trial so far."""
        P = self.exp.gains.P_at(k, self.exp.n, self.exp.dt)
        f = self.exp.gains.backoff ** self.failures
        return [f * p for p in P] if f != 1.0 else P

    def start(self, k: int, pace: Pace | None = None) -> TrialStart:
        e = self.exp
        self._length, S_k = self.draw(k)
        M_d, C_d, K_d = e.impedance.at(k)
        msg = TrialStart(experiment=e.name, iteration=k, nonce=secrets.randbits(NONCE_BITS), samples=S_k, dt=e.dt, nominal=e.samples, M_d=M_d, C_d=C_d,
                         K_d=K_d, P=self.P_at(k), pace=pace)
        self._reports, self._halts, self._lost, self._causes = {}, {}, {}, []
        self._target, self._stopped, self._end = None, False, None
        self._running = msg
        self.bus.publish(keys.trial_start(e.name), msg)
        return msg

    @property
    def halt_at(self) -> int | None:
        """The sample the running trial was told to end at, if a stop named one."""
        return self._target if self._target is not None and self._target >= 0 else None

    @property
    def stopping(self) -> bool:
        """The running trial was ended early (a stop was sent)."""
        return self._stopped

    def stop(self, reason: str, at_sample: int | None = None) -> None:
        """End the running trial early: at once, or after ``at_sample`` samples
        (``dilic stop --at-sample``; deterministic, the same in every transport)."""
        run = self._running
        if run is None or self._end is not None or (at_sample is not None and at_sample >= run.samples):
            return  # no trial, or it ends before that sample anyway
        self._causes.append((-1 if at_sample is None else at_sample, 0,
                             ends.status(ends.STOPPED, reason, sample=at_sample)))
        self._halt_at(at_sample)

    def _halt_at(self, at_sample: int | None) -> None:
        if at_sample is not None and self._target is not None and at_sample >= self._target:
            return
        self._stopped = True
        self._target = at_sample if at_sample is not None else -1
        run = self._running
        self.bus.publish(keys.trial_stop(self.exp.name), TrialStop(
            experiment=self.exp.name, iteration=run.iteration, nonce=run.nonce, at_sample=at_sample,
            reason=_first(self._causes)[2].text if self._causes else "stopped"))

    def _on_halted(self, key: str, msg: Message) -> None:
        run = self._running
        i = keys.agent_id(key)
        if not isinstance(msg, Halted):
            return self.refuse("not a halt on a halt key")
        if msg.experiment != self.exp.name or msg.agent != i or i not in self.ids:
            return self.refuse("a halt whose agent or experiment does not match its key")
        if run is None or msg.iteration != run.iteration:
            self.stale += 1
            return
        if msg.nonce != run.nonce:
            return self.refuse(NOT_THIS_START.format("halt"))
        if msg.samples > run.samples:
            return self.refuse("a halt past the trial's last sample")
        heard = self._neighbours[i]
        if not all(len(h) == 2 and h[0] in heard and 0 <= h[1] <= run.samples for h in msg.heard) \
                or len({h[0] for h in msg.heard}) != len(msg.heard):
            return self.refuse("a halt whose heard list is not [neighbour, sample] pairs within the trial")
        cause = msg.cause
        if cause is not None and not self._own(i, msg.samples, cause):
            # Blame: a halt's cause is its sender's own (its arm, its wait, the neighbour it
            # saw go). One that names another agent is refused; the halt still counts, and
            # the trial ends there on the sender's word, naming the sender.
            self.refuse("a halt whose cause does not name its sender")
            cause = ends.status(ends.ERROR, f"agent {i} halted at sample {msg.samples} giving a cause that does not "
                                f"name it (refused)", agent=i, sample=msg.samples)
            msg = Halted(experiment=msg.experiment, iteration=msg.iteration, nonce=msg.nonce, agent=i, samples=msg.samples,
                         cause=cause, heard=msg.heard)
        self._halts[i] = msg
        if cause is not None and self._end is None:
            # one agent could not go on: the trial ends there for the whole team
            self._causes.append((msg.samples, i, cause))
            self._halt_at(msg.samples)
        self._maybe_end()

    def _own(self, i: int, samples: int, cause: Ending) -> bool:
        """Whether ``cause``, in agent i's halt after ``samples`` samples, is one agent i can
        give: its own breach, error, timeout or deadline (``agent i ...``), or a neighbour j it
        saw go (``agent j, seen gone by agent i at sample ...``), at the sample it halted on."""
        if cause.sample != samples:
            return False
        if cause.kind == ends.LOST:
            return cause.agent in self._neighbours[i] and cause.detail == \
                f"agent {cause.agent}, seen gone by agent {i} at sample {samples}"
        return (cause.kind in (ends.SAFETY, ends.DIVERGED, ends.ERROR, ends.TIMEOUT, ends.DEADLINE)
                and cause.agent == i and cause.detail.startswith((f"agent {i} ", f"agent {i},")))

    def _on_report(self, key: str, msg: Message) -> None:
        i, end = keys.agent_id(key), self._end
        if not isinstance(msg, AgentReport):
            return self.refuse("not a report on a report key")
        if msg.experiment != self.exp.name or msg.agent != i or i not in self.ids:
            return self.refuse("a report whose agent or experiment does not match its key")
        if end is None or msg.iteration != end.iteration:
            self.stale += 1
            return
        if msg.nonce != end.nonce:
            return self.refuse(NOT_THIS_START.format("report"))
        if self._running is None:  # the trial's result is taken (the next waits): its agent sent it again
            self.repeats += 1
            return
        fault = self._report_fault(i, msg, end)
        if fault is not None:
            return self.refuse(f"a report {fault}")
        if i in self._reports:  # its agent sent it again (no trial started since): the first one stands
            self.repeats += 1
            return
        self._reports[i] = msg

    def _report_fault(self, i: int, rep: AgentReport, end: TrialEnd) -> str | None:
        """What in agent i's report of the trial that ended with ``end`` is not what the
        metrics need (a trajectory of the team's samples, profiles of every sample), or None."""
        S, n, p, k = self.exp.samples, self.exp.n, self._p[i], end.iteration
        if rep.samples != end.samples or rep.status != end.status:
            return "whose samples or status are not the trial's end"
        if not 0 <= rep.base < k:
            return "learned from a trial that is not an earlier one"
        if any(getattr(rep, f).shape != (end.samples, n) for f in ("q", "qd", "tau_l", "tau", "delta")):
            return "whose trajectory is not (samples, joints)"
        if rep.alpha.shape != (S,) or rep.theta.shape != (S, p) or rep.sigma.shape != (S, n) or rep.r.shape != (S, n):
            return "whose profiles are not (samples of a trial, their lengths)"
        t = rep.timing
        if (t is None) != (self._running.pace is None):
            return "with a timing for an unpaced trial, or none for a paced one"
        if t is not None and (t.periods > self._running.samples + 1 or not all(
                math.isfinite(x) for x in (t.late_p50, t.late_p99, t.late_max, t.clock_offset or 0.0))):
            return "whose timing is not of this trial"
        return None

    def agent_lost(self, i: int, why: str) -> None:
        """Agent i's process is gone: the running trial ends for everyone, and its
        report is not awaited (its row says how far its neighbours saw it get)."""
        if self._running is not None and i in self.ids and i not in self._reports and i not in self._lost:
            self._lost[i] = why
            if self._end is None:  # after the team's end it only leaves its rows empty (see result)
                self._causes.append((self._progress(i), i, ends.status(ends.LOST, f"agent {i}, {why}", agent=i,
                                                                       sample=self._progress(i))))
                self._halt_at(None)
                self._maybe_end()

    def _progress(self, i: int) -> int:
        # How far a lost agent got: its own word if it halted, else the last of its
        # states that a neighbour received (it had stepped that many samples).
        if i in self._halts:
            return self._halts[i].samples
        return max((s for h in self._halts.values() for j, s in h.heard if j == i), default=0)

    def _maybe_end(self) -> None:
        """Once every agent has halted (or is gone), the team's trial ends on the last
        sample all of them completed; the agents keep their learning up to there."""
        run = self._running
        if self._end is not None or any(i not in self._halts and i not in self._lost for i in self.ids):
            return
        samples = min(self._halts[i].samples if i not in self._lost else self._progress(i) for i in self.ids)
        if self._target is not None and self._target >= 0:  # agents ahead of a stop's sample halt past it
            samples = min(samples, self._target)
        status = _first([(s if s >= 0 else samples, a, e) for s, a, e in self._causes])[2] if self._causes \
            else ends.COMPLETED
        if status.kind == ends.COMPLETE and samples < run.samples:  # cannot happen: someone halted early for a reason
            status = ends.status(ends.ERROR, f"the team halted at sample {samples} of {run.samples} without a cause")
        self._end = TrialEnd(experiment=self.exp.name, iteration=run.iteration, nonce=run.nonce, samples=samples,
                             status=status)
        self.bus.publish(keys.trial_end(self.exp.name), self._end)

    def missing(self) -> list[int]:
        """Agents whose report of the running trial is still awaited."""
        return [i for i in self.ids if i not in self._reports and i not in self._lost]

    def complete(self) -> bool:
        return self._running is not None and self._end is not None and not self.missing()

    def result(self) -> TrialResult:
        """Metrics of the running trial from every report (call when :meth:`complete`)."""
        start, end = self._running, self._end
        gains = self.exp.gains_at(start.iteration)
        agents = {}
        unreported = [i for i in self.ids if i in self._lost and i not in self._reports]  # theirs may have come in
        for i in unreported:
            self._reports[i] = self._lost_report(i)
        for i in self.ids:
            rep = self._reports[i]
            if rep.base != start.iteration - 1:
                log.warning("trial %d: agent %d learned from the profiles of trial %d, not %d "
                            "(it had no checkpoint of this run after trial %d)",
                            start.iteration, i, rep.base, start.iteration - 1, rep.base)
            agents[i] = agent_result(rep, self._q0, self._q0d, self.exp.agent(i).offset, gains.lam, self.exp.dt)
        status = end.status
        if unreported and status.kind == ends.COMPLETE:
            # the team ran the trial through (a loss before its end would have ended it
            # early), but what an agent ran never came: its rows are empty, and the
            # trial must not read as complete
            i = unreported[0]
            status = ends.status(ends.LOST, f"agent {i}'s report never came ({self._lost[i]} after the "
                                            f"trial ended at sample {end.samples})", agent=i, sample=end.samples)
        self._running = None
        self._lost = {}
        if status.kind in ends.FAILURES:
            self.failures += 1
        return TrialResult(iteration=start.iteration, samples=start.samples, trial_length=self._length,
                           agents=agents, executed=end.samples, status=status)

    def _lost_report(self, i: int) -> AgentReport:
        # Its trajectory and this trial's learning died with it; it resumes from its
        # checkpoint of the trial before.
        n, empty = self.exp.n, np.zeros((0, self.exp.n))
        p = arms.params(self.slices[i].arm)
        return AgentReport(
            experiment=self.exp.name, iteration=self._running.iteration, nonce=self._running.nonce, agent=i,
            samples=0, status=self._end.status, base=self._running.iteration - 1,
            q=empty, qd=empty, tau_l=empty, tau=empty, delta=empty,
            alpha=np.zeros(0), theta=np.zeros((0, p)), sigma=np.zeros((0, n)), r=np.zeros((0, n)),
        )
