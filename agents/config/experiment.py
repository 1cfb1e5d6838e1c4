"""The experiment: one typed, validated description of a run, read from TOML.

The paper's experiment (ALGORITHM.md, name ``paper``) is the default of every
field. :func:`load` and :func:`parse` refuse a bad configuration before anything
runs, with a :class:`ConfigError` that names the field and the fix.
"""

from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..core import trial_length as tl
from ..core.graph import Graph, make_graph
from ..core.impedance import ImpedanceGains, split
from ..core.signals import JointSignal, Signal, Sinusoid
from ..errors import ConfigError
from . import tomlout


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _sin(amplitude: float, freq_hz: float, fn: str = "sin") -> Sinusoid:
    return Sinusoid(amplitude=amplitude, freq_hz=freq_hz, fn=fn)


FILE_FIELDS = ("joints", "base", "tip", "friction", "armature", "mjcf", "q_min", "q_max", "qd_max")  # of one URDF file
TWO_LINK_DEFAULTS = {"m": 1.0, "l": 1.0, "lc": 0.5, "I": 0.5, "g": 9.81}  # the paper's arm (ALGORITHM.md 2)


# A ROS 2 name (docs.ros.org, "Topic and Service name mapping"): relative or absolute,
# of letters, digits, underscores and slashes, no empty token, no token led by a digit.
_ROS_NAME = re.compile(r"/?(?:[A-Za-z_][A-Za-z0-9_]*)(?:/[A-Za-z_][A-Za-z0-9_]*)*")


class Ros2Topics(Strict):
    """plant = "ros2": where the robot is (docs/plants.md, "A robot behind ROS 2")."""

    # the robot's namespace ("": none); the topics below are relative to it unless they
    # start with "/"
    namespace: str = ""
    # std_msgs/Float64MultiArray, the torque [N m] in the arm's joint order (ros2_control's
    # effort_controllers/JointGroupEffortController, a forward command controller)
    command: str = "effort_controller/commands"
    # sensor_msgs/JointState, q and q' matched by joint name (joint_state_broadcaster)
    state: str = "joint_states"
    # sensor_msgs/JointState the agent publishes at each trial's start: the start q and q'
    # the robot must be taken to (a lab's node, or a simulator's reset)
    start: str = "dilic/start"
    timeout: float = Field(default=1.0, gt=0)  # [s] for the robot's state after each command
    start_timeout: float = Field(default=30.0, gt=0)  # [s] for the robot to reach the start
    start_tolerance: float = Field(default=1e-3, gt=0)  # [rad] the start is reached within it
    reliability: Literal["reliable", "best_effort"] = "reliable"  # the QoS of all three topics
    use_sim_time: bool = False  # the node's clock: the robot's /clock (a simulator's)

    @model_validator(mode="after")
    def _names(self) -> Ros2Topics:
        if self.namespace and not (self.namespace.startswith("/") and _ROS_NAME.fullmatch(self.namespace)):
            raise ValueError(f"ros2.namespace = {self.namespace!r}: give an absolute ROS 2 name, e.g. \"/arm1\" "
                             f"(letters, digits, _ and /), or \"\" for none")
        for fld in ("command", "state", "start"):
            v = getattr(self, fld)
            if not _ROS_NAME.fullmatch(v):
                raise ValueError(f"ros2.{fld} = {v!r} is not a ROS 2 topic name: letters, digits, _ and /, no "
                                 f"empty part and none led by a digit (e.g. \"effort_controller/commands\")")
        if len({self.command.lstrip("/"), self.state.lstrip("/"), self.start.lstrip("/")}) < 3:
            raise ValueError(f"ros2: command, state and start must be three topics (got {self.command!r}, "
                             f"{self.state!r}, {self.start!r})")
        return self


class Arm(Strict):
    """One arm: the controller's model of it and the plant that runs it (docs/plants.md)."""

    # The controller's model: "two_link", the paper's planar arm (the parameters
    # below), or "urdf", any serial arm of a URDF file, through Pinocchio.
    model: Literal["two_link", "urdf"] = "two_link"
    # two_link only (omitted: the paper's values; a URDF arm takes its own from its file)
    m: float | None = Field(default=None, gt=0)  # link mass [kg], 1.0
    l: float | None = Field(default=None, gt=0)  # link length [m], 1.0
    lc: float | None = Field(default=None, gt=0)  # joint to centre of mass [m], 0.5
    I: float | None = Field(default=None, gt=0)  # link inertia about its centre of mass [kg m^2], 0.5
    g: float | None = None  # gravity [m/s^2], 9.81 (a URDF arm: 9.81 along the world's -z)
    # urdf: the file (relative to the configuration file; "example-robot-data:<path>"
    # names a file of that package), and the joints to use, from the base outwards
    # (omitted: every movable joint, or those between base and tip; the others are
    # locked at 0). base: the link the arm is mounted on (omitted: the file's root),
    # for an arm of a larger robot (a TIAGo's: base = "torso_lift_link"); tip: its last
    # link (omitted: everything below base).
    urdf: str | None = None
    joints: list[str] | None = None
    base: str | None = None
    tip: str | None = None
    # urdf, plant "model": the URDF's joint friction. Its damping (<dynamics damping>)
    # acts in the plant as viscous friction where RK4 can integrate it at this dt, and
    # is refused where it cannot (the xArm7's damping on its wrist's inertia is 14 times
    # past RK4's stability at dt = 1 ms, a TIAGo's 250 times). Its Coulomb friction
    # (<dynamics friction>) is too stiff at rest for RK4: refused. "ignore": the plant
    # runs without either. plant = "mujoco" applies both (damping, frictionloss).
    friction: Literal["ignore"] | None = None
    # urdf: each joint's reflected motor inertia [kg m^2] (the rotor's inertia times the
    # gear ratio squared), one value for every joint or one per joint, on M's diagonal in
    # the model and the model plant alike (Pinocchio's armature). A URDF holds none, and
    # on a wrist it can be the larger part: a TIAGo's last link has 4e-6 kg m^2 of its own.
    # plant = "mujoco": give it in the MJCF (<joint armature>).
    armature: float | list[float] | None = None
    # The plant: "model", the model's own dynamics integrated by RK4 (the paper's
    # simulation); "mujoco", MuJoCo's physics from an MJCF file (mjcf, relative to
    # the configuration file; omitted for a urdf arm: MuJoCo reads the same URDF),
    # with joints of the model's names, in the same order;
    # or "adapter", your own (a hardware arm): adapter = "module:factory", imported
    # on the agent's host (docs/plants.md says what it must implement).
    # "ros2": a robot behind ROS 2 (ros2_control's effort controller and joint states,
    # or a simulator behind them), on the topics of ros2 (omitted: its defaults).
    plant: Literal["model", "mujoco", "adapter", "ros2"] = "model"
    mjcf: str | None = None
    adapter: str | None = None
    ros2: Ros2Topics | None = None
    # Joint limits: a state beyond them ends the trial for the team, as a safety
    # stop (the paper's runs stay below 1 rad and 1 rad/s). Omitted: the URDF's
    # limits for a urdf arm; -pi, pi and 10 rad/s for the two-link arm.
    q_min: list[float] | None = None  # lowest joint angles [rad]
    q_max: list[float] | None = None  # highest joint angles [rad]
    qd_max: list[float] | None = None  # highest joint speeds |q'| [rad/s]

    @model_validator(mode="after")
    def _limits(self) -> Arm:
        from . import model_files
        from ..core import arms

        if self.model == "two_link":
            given = [f for f in ("urdf", "joints", "base", "tip", "friction", "armature") if getattr(self, f) is not None]
            if given:
                raise ValueError(f"{', '.join(given)}: for model = \"urdf\"; set model = \"urdf\" or remove them")
            for f, v in TWO_LINK_DEFAULTS.items():
                if getattr(self, f) is None:
                    object.__setattr__(self, f, v)
            n, defaults = 2, ([-math.pi] * 2, [math.pi] * 2, [10.0] * 2)
        else:
            given = [f for f in TWO_LINK_DEFAULTS if getattr(self, f) is not None]
            if given:
                raise ValueError(f"{', '.join(given)}: parameters of the two-link arm; a URDF arm's masses, lengths "
                                 f"and inertias come from its file: remove them")
            if self.urdf is None:
                raise ValueError("model = \"urdf\" needs urdf = \"<file>\" (relative to the configuration file)")
            model = arms.UrdfModel(model_files.read(self.urdf, "urdf"), _tuple(self.joints), base=self.base,
                                   tip=self.tip)
            n, defaults = model.n, model.limits()
            if self.armature is not None:
                arm = [float(self.armature)] * n if isinstance(self.armature, (int, float)) else self.armature
                if len(arm) != n or not all(math.isfinite(a) and a >= 0 for a in arm):
                    raise ValueError(f"armature = {self.armature}: give one value >= 0 [kg m^2] for every joint, "
                                     f"or one per joint ({n}: {list(model.joints)})")
                if self.plant == "mujoco":
                    raise ValueError("armature with plant = \"mujoco\": MuJoCo takes it from its model; give it "
                                     "there (<joint armature=...>) and remove it here")
                object.__setattr__(self, "armature", [float(a) for a in arm])
            m = model.model
            rubbing = [j for j, f in zip(model.joints, m.friction) if f > 0]
            if rubbing and self.plant == "model" and self.friction is None:
                raise ValueError(f"the URDF gives joints {rubbing} Coulomb friction (<dynamics friction>), which the "
                                 f"model plant cannot integrate (too stiff at rest for RK4 at a sample time); set "
                                 f"arm.friction = \"ignore\" to run the arm without it, or arm.plant = \"mujoco\" "
                                 f"(MuJoCo applies it)")
        if self.plant == "mujoco":
            if self.mjcf is None and self.model == "urdf":
                object.__setattr__(self, "mjcf", self.urdf)  # MuJoCo reads the same URDF
            if self.mjcf is None:
                raise ValueError("plant = \"mujoco\" needs mjcf = \"<file>\", the arm's MuJoCo model")
            joints = arms.TWO_LINK_JOINTS if self.model == "two_link" else model.joints
            arms.check_mujoco(model_files.read(self.mjcf, "mjcf"), joints)
        elif self.mjcf is not None:
            raise ValueError("mjcf is for plant = \"mujoco\"; set plant = \"mujoco\" or remove it")
        if self.plant == "adapter":
            if not (self.adapter and re.fullmatch(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*", self.adapter)):
                raise ValueError(f"plant = \"adapter\" needs adapter = \"module:factory\" (got {self.adapter!r}), "
                                 f"e.g. adapter = \"my_lab.panda:connect\"")
        elif self.adapter is not None:
            raise ValueError("adapter is for plant = \"adapter\"; set plant = \"adapter\" or remove it")
        if self.plant == "ros2":
            if self.ros2 is None:
                object.__setattr__(self, "ros2", Ros2Topics())
        elif self.ros2 is not None:
            raise ValueError("ros2 is for plant = \"ros2\"; set plant = \"ros2\" or remove it")
        for fld, default in zip(("q_min", "q_max", "qd_max"), defaults):
            v = getattr(self, fld)
            if v is None:
                object.__setattr__(self, fld, list(default))
                continue
            if len(v) != n:
                raise ValueError(f"{fld} has {len(v)} entries; the arm has n = {n} joints, give {n}")
            if not all(math.isfinite(x) for x in v):
                raise ValueError(f"{fld} = {v}: give finite limits (a very large one, e.g. 1e300, is no limit)")
        for j, (lo, hi) in enumerate(zip(self.q_min, self.q_max)):
            if not lo < hi:
                raise ValueError(f"joint {j + 1}: q_min = {lo} is not below q_max = {hi}")
        if not all(v > 0 for v in self.qd_max):
            raise ValueError(f"qd_max = {self.qd_max}: give speed limits > 0")
        return self

    @property
    def n(self) -> int:
        return len(self.q_min)


def _tuple(v: list[str] | None) -> tuple[str, ...] | None:
    return tuple(v) if v is not None else None


class AgentSpec(Strict):
    """One manipulator of the team."""

    id: int = Field(ge=1)  # agent id, from 1
    offset: list[float]  # formation offset eps_i0 (n,) [rad]
    # Its arm; omitted: the experiment's [arm]. Fields given here override the
    # experiment's one by one (e.g. other joint limits for one agent); an arm of
    # another URDF file takes none of the fields that belong to the experiment's file
    # (joints, base, tip, friction, mjcf and the limits).
    arm: Arm | None = None
    interaction_force: Signal | None = None  # tau_e,i(t) [N m]; omitted = the experiment's
    disturbance: Signal | None = None  # d_i(t) [N m]; omitted = the experiment's


class Term(Strict):
    """A diagonal matrix that varies with the iteration k: ``value + per_k / k``."""

    value: list[float]  # (n,) diagonal at k = infinity
    per_k: list[float]  # (n,) coefficient of 1/k

    def at(self, k: int) -> list[float]:
        return [v + c / k for v, c in zip(self.value, self.per_k)]


class Impedance(Strict):
    """Desired impedance M_d x'' + C_d x' + K_d x = -tau_e (eq. 3), diagonal."""

    M_d: Term = Term(value=[1.0, 1.0], per_k=[0.0, 0.0])  # inertia [kg m^2]
    C_d: Term = Term(value=[15.4, 15.4], per_k=[0.1, 0.1])  # damping [N m s/rad]
    K_d: Term = Term(value=[6.0, 6.0], per_k=[1.5, 1.5])  # stiffness [N m/rad]

    def at(self, k: int) -> tuple[list[float], list[float], list[float]]:
        return self.M_d.at(k), self.C_d.at(k), self.K_d.at(k)


class Gains(Strict):
    """Feedback gain and learning rates (ALGORITHM.md sections 5-6)."""

    # P constant at 10: on the suite of docs/learning.md a ramp to 30 learned the paper's
    # pair faster but made most teams' error grow again after k = 100 and ended 107 of
    # 15000 trials on safety stops (10 with P = 10). A ramp: P_final and P_ramp.
    P: float | list[float] = 10.0  # diagonal of P at k = 1: one value for every joint, or (n,)
    P_final: float | list[float] | None = None  # P after the ramp; omitted = P throughout
    P_ramp: int = Field(default=20, ge=0)  # iterations over which P moves linearly to P_final
    eta_alpha: float = Field(default=0.1, ge=0)  # rate of alpha_hat
    # theta_hat and sigma_hat learn 5 and 10 times faster than the paper's 0.1: learning
    # from gamma_hat, a leader (which has no r_hat) was the worst agent of most teams
    # with the paper's rates (docs/learning.md). --exact-law: the paper's 0.1.
    eta_theta: float = Field(default=0.5, ge=0)  # rate of theta_hat
    # eta_sigma omitted: ETA_SIGMA_TWO_LINK for a team of two-link arms, ETA_SIGMA_URDF for
    # a team with a URDF arm (its learning of the disturbance at the suite's rate was the
    # slowest part on the real-arm suite; docs/learning.md, Real arms)
    eta_sigma: float | None = Field(default=None, ge=0)  # rate of sigma_hat
    eta_r: float = Field(default=10.0, ge=0)  # rate of r_hat (followers)
    # The law uses delta_i / (d_i + l_i), d_i + l_i being the sum of agent i's own
    # weights: its feedback and learning then act on about gamma_i however many
    # neighbours it has. false: the paper's law.
    normalise: bool = True
    # P and the learning rates are given for this sample time [s]; at a longer dt they
    # are scaled by dt_ref / dt (the gains per sample stay what they were tuned to).
    # 0 (the default): as given at any dt. Learning from gamma_hat, the scaling made
    # 2 ms learn slower and no safer on the suite (docs/learning.md).
    dt_ref: float = Field(default=0.0, ge=0)
    # A bound on each agent's loop gain per sample: alpha (P c_i (d_i + l_i) + Lambda) dt
    # <= loop_gain, applied as a lower alpha_max for the trial (c_i = 1 / (d_i + l_i)
    # when normalised, else 1). 0: alpha_max alone. Omitted: LOOP_GAIN (0.11) for a team
    # of two-link arms; for a team with a URDF arm LOOP_RATE_URDF dt (110 /s: 0.11 at
    # 1 ms, 0.22 at 2 ms), kept within the per-sample values measured (LOOP_GAIN_URDF).
    # docs/learning.md says why.
    loop_gain: float | None = Field(default=None, ge=0)
    # A second bound per sample, on the loop gain with the learning's own feedback and the
    # arm's gain in it: sigma_hat and r_hat learn from this trial's e at the same sample, so
    # the torque carries alpha D (eta_sigma + eta_r) e too, a feedback loop_gain does not
    # count, and the arm answers it lambda_i times as the law assumes (lambda_i as for
    # loop_inertia). alpha (P c_i (d_i + l_i) + Lambda + eta_sigma + eta_r) lambda_i dt <=
    # loop_total (eta_r for a follower only; lambda_i = 1 where D is not from the inertia),
    # applied as a lower alpha_max for the trial. 0: off. Omitted: LOOP_TOTAL_TWO_LINK (0)
    # for a team of two-link arms, LOOP_TOTAL_URDF for a team with a URDF arm (at 2 ms an
    # SO-101 follower's loop diverged without it; docs/learning.md, Real arms).
    loop_total: float | None = Field(default=None, ge=0)
    # The bounds above for a graph deeper than depth_ref hops (its most distant agent's
    # hops from a leader): the loop_gain of every agent whose D is not from the inertia
    # (the two-link arm's D = 1) at most depth_rate dt, and loop_total lowered in the
    # same ratio. A follower's gamma_hat forwards a neighbour's one-sample
    # jump to the next hop as it is, one hop per sample, and the follower's own answer
    # adds to it, so a pulse grows with every hop, as (1 + g) per hop, g the agent's gain
    # from e to its next velocity (alpha dt times its gains). Lines of 10-16 two-link arms
    # ended trials at 2 ms (from trial 1 on at 15 hops), and at 1 ms their max |gamma| at
    # k = 50 was 5-12 % of k = 1, with the bounds alone; with a loop rate of 20 /s none
    # ends a trial and it is 0.6-2.9 % (docs/learning.md, "Deep graphs"). With D from the
    # inertia the arm's gain is the law's already, and a UR5 line of 12 learned worse
    # under the cap. The deepest graphs the default was tuned and measured on have 6
    # hops. depth_ref = 0: off (the paper's law has no bound).
    depth_ref: int = Field(default=6, ge=0)
    depth_rate: float = Field(default=20.0, gt=0, allow_inf_nan=False)  # [1/s]
    # A bound per sample on the fastest loop through the arm (a two-link arm whose D is
    # 1 first; every arm with loop_arm_all, below): the law assumes M^-1 D near 1, and
    # the torque of step 9 also carries what sigma, r and theta learn from this
    # sample's e (theta through Psi Psi^T, whose gravity columns are g cos q) and the
    # neighbours' share of delta_i, which may move the other way. alpha_max dt X_i <=
    # loop_arm, X_i the largest eigenvalue of M(q)^-1 S(q) over the agent's nominal path
    # (coordinator.arm_loop), applied as a lower loop_gain (and loop_total in the same
    # ratio). 2 is the limit of a sampled first-order loop x <- (1 - g) x. Arms past the
    # two-link suite's ranges (a link of I = 0.12-0.16 kg m^2, or a heavy one gravity
    # loads) ended 99-100 of 100 trials at 2 ms without it; the suite's 1 ms points keep
    # their bytes (docs/learning.md, "Light arms"). 0: off (the paper's law has no bound).
    loop_arm: float = Field(default=2.0, ge=0, allow_inf_nan=False)
    # loop_arm for every agent, not only a two-link one whose D is 1: a URDF arm (and a
    # two-link arm with another D), with S = s_i D + w eta_theta Psi Psi^T D^-1 through
    # M(q)^-1 (D the law's at each pose of the path, the regressor's gravity columns in
    # the law's units). Measured, not adopted: an SO-101 leader that rang at the Nyquist
    # frequency at 2 ms (alpha dt X rising past 2 where its gravity columns grow against
    # its light wrist) still ended 56 of 100 trials (70 without), later in each trial,
    # where its velocities, and with them the Coriolis columns the bound takes at
    # q' = 0, grow; a mixed SO line of the suite learned worse (rms k = 100 0.195 % to
    # 5.5 %) (docs/learning.md, "Light arms"). false: the two-link arm with D = 1 only.
    loop_arm_all: bool = False
    # With an input scale from the inertia ("full", "inertia"): the bound takes the arm's
    # own gain along its way too, alpha (P c_i (d_i + l_i) + Lambda) dt lambda_i <= loop_gain,
    # lambda_i the largest eigenvalue of M(q)^-1 D over the agent's nominal path
    # q_0(t) + eps_i0 (every 10 ms; the coordinator computes it: D = M(q) at the start
    # pose only, and a light arm's M moves far from it). false: the bound without it.
    loop_inertia: bool = False
    # After a trial that ended on a safety stop or a divergence: every agent keeps
    # the profiles it started that trial from (revert), and P of every later trial
    # is multiplied by backoff (once per such trial). Off by default: on the suite
    # they made the late failures more frequent (docs/learning.md). revert = false,
    # backoff = 1: learning takes such a trial like any short one (the paper's law).
    revert: bool = False
    backoff: float = Field(default=1.0, gt=0, le=1)
    # Learn from gamma_hat_i, the agent's estimate of its own impedance error, instead
    # of c_i delta_i (the feedback stays P c_i delta_i). A leader knows gamma_i; a
    # follower knows gamma_i - gamma_j for each neighbour j, and adds it to the
    # gamma_hat_j its neighbours one hop nearer a leader send with their states. With
    # delta_i = (Omega gamma)_i, an error the team shares (Omega's slowest mode) gives a
    # small delta_i and learning along it stalls; gamma_hat does not vanish there.
    # false: the paper's law. docs/learning.md has the measurements.
    estimate: bool = True
    # After each trial the profiles at sample 0 take the values at sample 1: the law
    # never learns at sample 0 (gamma(0) = delta(0) = 0 from the aligned start), which
    # left a kick at the start of every trial. false: the paper's law.
    hold_start: bool = True
    # After each trial (and hold_start), theta_hat at the samples of the trial's first
    # start_line seconds continues the straight line through its two samples after them
    # (clipped to bounds.theta). Those samples are learned from the start transient that
    # their own torque makes one sample later; on light wrists their theta swung away
    # and kept the transient going. 0: off (the paper's law). Omitted: START_LINE_URDF
    # (6 ms) for a team with a URDF arm, START_LINE_TWO_LINK for two-link arms.
    # docs/learning.md, "The start of the trial", has the measurements.
    start_line: float | None = Field(default=None, ge=0, allow_inf_nan=False)
    # After each trial (and start_line), a follower more than hold_hops hops from a
    # leader gives its profiles' first h samples (h its hops) the values of sample h.
    # In the first h samples of a trial its gamma_hat holds no leader's error yet, only
    # its differences to its nearer neighbours; what each hop leaves of it there adds
    # along the line, and was the largest error left on lines of 12-15 hops (max
    # |gamma| at k = 50 up to 2.9 % of k = 1). Held for every follower, it cost the
    # shallow teams (the two-link suite: max k = 50 0.3-0.65 % to 0.48-1.07 %); the
    # deepest graphs the default was tuned on have 6 hops, as for depth_ref.
    # docs/learning.md, "Deep graphs", has the measurements. 0: off (the paper's law).
    hold_hops: int = Field(default=6, ge=0)
    # A leader's sigma learns at eta_sigma + leader_sigma_r eta_r; 1: the rate at which a
    # follower learns its per-sample torque (a follower's sigma and r both learn from
    # one e; a leader knows r_i and has only sigma). Where the regressor's columns
    # vanish along the path (the two-link arm's g cos(q1 + q2) at q1 + q2 = pi/2),
    # theta learns nothing and these rates are all that learn: a leader's error there
    # stayed (seed 2030's line 08: max |gamma| at k = 50 2 % of k = 1, 0.7 % with 1).
    # The slice carries the leader's rate as its eta_sigma, and the bounds on alpha
    # count it. An option, measured and not the default: it lowers most real-arm
    # points' errors and costs the 3-link line and tree at 2 ms (docs/learning.md,
    # "The deep lines' mid-trial hump, and a leader's error where theta cannot
    # learn"). 0: eta_sigma (the paper's law).
    leader_sigma_r: float = Field(default=0.0, ge=0, allow_inf_nan=False)
    # After a trial longer than any before it, the samples beyond it (which no trial
    # has reached: they hold the initial profiles) take the profiles of its last
    # sample. Without it, each trial that ran further than the others before it had
    # its error jump back near the first trial's at its end. false: the paper's law
    # (profiles of samples never reached stay as they started).
    extend: bool = True
    # theta_hat before the first trial: "zero", the paper's; "model", a URDF arm's own
    # parameters (the URDF's inertias, its base parameters in the law's units) at every
    # sample, a prior the law then corrects: the first trial starts gravity-compensated
    # by the model. The two-link arm always starts from zero.
    theta0: Literal["zero", "model"] = "zero"

    # The input scale D: the law drives the arm through D^-1 (its torque is D times the
    # paper's and its regressor D^-1 Psi), a change of torque units per joint. The law's
    # gains assume an inertia near 1 kg m^2 at every joint, as the paper's arm has; a
    # Panda's wrist has 0.007. "inertia": D = the diagonal of the model's M(q) at the
    # agent's start pose; "full": D = the whole M(q) there (the joints' coupling too);
    # "unit": D = 1, the paper's law; or (n,) values [kg m^2].
    # Omitted: "full" for a urdf arm, "unit" for the two-link arm (docs/plants.md).
    input_scale: Literal["unit", "inertia", "full"] | list[float] | None = None
    # An input scale from the inertia ("full", "inertia") that moves along a path: along
    # the trial the pose moves M away from the start's, and with it the arm's gain from
    # the law's (a light SO-101 leader learned slowly where M had fallen). "leaders": a
    # leader's D is M(q) at every sample of its nominal path q_0(t) + eps_i0, which it
    # knows, from trial 1 on; a follower's stays at its start pose (it does not know the
    # reference, and learns nothing of it from this). "own": every agent's D is M(q) at
    # its own pose of the last trial that reached each sample, taken every 10 ms, its
    # start pose where none did yet (trial 1 is the start pose's). "off" (false): D at
    # the start pose; true is "own". Omitted: INPUT_PATH_URDF for a team with a URDF
    # arm, else "off". docs/learning.md, "A leader's input scale along its nominal path"
    # and "The input scale along the path", has the measurements.
    input_path: Literal["off", "own", "leaders"] | None = None

    @field_validator("input_path", mode="before")
    @classmethod
    def _path_bool(cls, v):
        """true / false, the values of before "leaders" (results folders written then): "own" / "off"."""
        return {True: "own", False: "off"}.get(v, v) if isinstance(v, bool) else v

    def P_at(self, k: int, n: int, dt: float | None = None) -> list[float]:
        """Diagonal of P at iteration k: P, moving linearly to P_final by k = 1 + P_ramp
        (scaled by dt_ref / dt when dt is longer than dt_ref)."""
        p0 = _diag(self.P, n)
        scale = self.dt_scale(dt) if dt is not None else 1.0
        if self.P_final is None:
            return [scale * a for a in p0] if scale != 1.0 else p0
        p1 = _diag(self.P_final, n)
        w = 1.0 if self.P_ramp == 0 else min(1.0, (k - 1) / self.P_ramp)
        out = [a + w * (b - a) for a, b in zip(p0, p1)]
        return [scale * a for a in out] if scale != 1.0 else out

    def dt_scale(self, dt: float) -> float:
        """The factor on P and the learning rates at sample time dt: min(1, dt_ref / dt)."""
        return min(1.0, self.dt_ref / dt) if self.dt_ref > 0 else 1.0

    def rates_at(self, dt: float) -> dict[str, float]:
        """eta_alpha, eta_theta, eta_sigma, eta_r at sample time dt."""
        f = self.dt_scale(dt)
        rates = dict(eta_alpha=self.eta_alpha, eta_theta=self.eta_theta, eta_sigma=self.eta_sigma, eta_r=self.eta_r)
        return {k: f * v for k, v in rates.items()} if f != 1.0 else rates


def _diag(v: float | list[float], n: int) -> list[float]:
    return [float(v)] * n if isinstance(v, (int, float)) else [float(x) for x in v]


class Bounds(Strict):
    """Saturation bounds of the learned profiles (the paper's P(.))."""

    alpha_min: float = Field(default=0.1, gt=0)  # lower bound of alpha_hat
    alpha_max: float = Field(default=20.0, gt=0)  # upper bound of alpha_hat
    theta: float = Field(default=20.0, gt=0)  # |theta_hat| <= theta
    sigma: float = Field(default=20.0, gt=0)  # |sigma_hat| <= sigma
    r: float = Field(default=50.0, gt=0)  # |r_hat| <= r


class QFilter(Strict):
    """Zero-phase low-pass of the learned profiles between trials (section 5b)."""

    # cut-off [Hz]; 0 = off, the paper's exact law. Omitted: F_Q_TWO_LINK for a team of
    # two-link arms (ALGORITHM.md's 10 Hz); F_Q_URDF (40 Hz) for a team with a URDF arm,
    # whose light links need the first samples of a trial learned, kept within the
    # cut-offs per sample measured (F_Q_DT_URDF; docs/learning.md, Real arms)
    f_q: float | None = Field(default=None, ge=0)


F_Q_TWO_LINK = 10.0
F_Q_URDF = 40.0  # [Hz] for a team with a URDF arm
F_Q_DT_URDF = (0.04, 0.08)  # ... with f_q dt (cycles per sample) within these: measured at 1 and 2 ms
LOOP_GAIN = 0.11  # per sample, for a team of two-link arms
LOOP_RATE_URDF = 110.0  # [1/s] loop_gain / dt for a team with a URDF arm
LOOP_GAIN_URDF = (0.11, 0.22)  # ... with loop_gain within these: measured at 1 and 2 ms
ETA_SIGMA_TWO_LINK, ETA_SIGMA_URDF = 1.0, 4.0
START_LINE_TWO_LINK, START_LINE_URDF = 0.0, 0.006  # [s]
# per sample: below 1.156-1.228, where the SO-101 follower of the suite's team 16 began to
# diverge at 2 ms; with loop_gain's 0.11 at 1 ms it binds only where lambda_i > 6.7 (K_i 25)
LOOP_TOTAL_TWO_LINK, LOOP_TOTAL_URDF = 0.0, 1.15
# "leaders": every target on 38 of the real-arm suite's 48 points (36 with "off"), every
# one without a TIAGo arm, and 32 of seed 2028's (32); "own" met 37 and 30, and ended 99
# trials early on seed 2028's team 19 at 1 ms (1 without): docs/learning.md, "A leader's
# input scale along its nominal path" and "The input scale along the path"
INPUT_PATH_URDF = "leaders"


def urdf_defaults(dt: float) -> tuple[float, float]:
    """f_q [Hz] and loop_gain of a team with a URDF arm at sample time ``dt``: 40 Hz
    and 110 /s, each kept within the per-sample values measured at 1 and 2 ms (so
    40 Hz and 0.11 at 1 ms, 40 Hz and 0.22 at 2 ms, 20 Hz and 0.22 at 4 ms)."""
    f_q = min(max(F_Q_URDF, F_Q_DT_URDF[0] / dt), F_Q_DT_URDF[1] / dt)
    return f_q, min(max(LOOP_RATE_URDF * dt, LOOP_GAIN_URDF[0]), LOOP_GAIN_URDF[1])


def _paper_agents() -> list[AgentSpec]:
    return [AgentSpec(id=1, offset=[0.1, 0.1]), AgentSpec(id=2, offset=[0.2, 0.2])]


class Experiment(Strict):
    """One experiment. Every default is the paper's (ALGORITHM.md)."""

    name: str = Field(default="paper", pattern=r"^[A-Za-z0-9_\-]+$")  # key-expression-safe name
    arm: Arm = Arm()  # every agent's arm, unless an agent gives its own
    agents: list[AgentSpec] = Field(default_factory=_paper_agents)  # the team
    edges: list[tuple[int, int, float]] = [(1, 2, 1.0)]  # undirected edges [i, j] or [i, j, a_ij]
    leaders: list[int] = [1]  # agents that know the reference (l_i = 1)
    reference: Signal = Signal(joints=[
        JointSignal(offset=0.27, terms=[_sin(0.27, 0.25)]),
        JointSignal(offset=0.27, terms=[_sin(0.27, 0.25, "cos")]),
    ])  # q_0(t) [rad]
    interaction_force: Signal = Signal(joints=[
        JointSignal(terms=[_sin(2.5, 0.25)]), JointSignal(terms=[_sin(2.5, 0.25)]),
    ])  # tau_e(t) [N m], measured
    disturbance: Signal = Signal(joints=[
        JointSignal(terms=[_sin(0.1, 2.0)]), JointSignal(terms=[_sin(0.2, 2.5, "cos")]),
    ])  # d(t) [N m], unknown to the controller
    impedance: Impedance = Impedance()  # iteration-varying desired impedance
    gains: Gains = Gains()  # feedback gain and learning rates
    bounds: Bounds = Bounds()  # saturation bounds of the profiles
    q_filter: QFilter = QFilter()  # between-trial filter; f_q = 0 is the exact law
    trial_length: tl.TrialLength = tl.Mixture()  # distribution of T_k
    T: float = Field(default=12.0, gt=0)  # nominal trial length [s]
    dt: float = Field(default=0.001)  # sample time [s]
    iterations: int = Field(default=50, ge=1)  # number of trials
    seed: int = Field(default=0, ge=0)  # seed of the trial-length draws

    @model_validator(mode="before")
    @classmethod
    def _agents_arms(cls, data: Any) -> Any:
        # each agent's arm: the experiment's, with the fields the agent gives on top
        if not isinstance(data, dict) or not isinstance(data.get("agents"), list):
            return data
        team = data.get("arm", {})
        team = team.model_dump(exclude_none=True) if isinstance(team, Arm) else team
        if not isinstance(team, dict):
            return data
        agents = []
        for a in data["agents"]:
            if isinstance(a, dict) and isinstance(a.get("arm"), dict):
                own = a["arm"]
                if own.get("model", team.get("model", "two_link")) != team.get("model", "two_link"):
                    merged = own  # another model: nothing of the team's arm applies
                elif own.get("urdf", team.get("urdf")) != team.get("urdf"):
                    # another file: what names its joints and links, or bounds them, is its own
                    merged = {**{k: v for k, v in team.items() if k not in FILE_FIELDS}, **own}
                else:
                    merged = {**team, **own}
                if isinstance(own.get("ros2"), dict) and isinstance(team.get("ros2"), dict) and merged is not own:
                    merged["ros2"] = {**team["ros2"], **own["ros2"]}  # e.g. an agent's own namespace alone
                a = {**a, "arm": merged}
            agents.append(a)
        return {**data, "agents": agents}

    @field_validator("edges", mode="before")
    @classmethod
    def _edge_weights(cls, v: Any) -> Any:
        if isinstance(v, list):
            return [list(e) + [1.0] if isinstance(e, (list, tuple)) and len(e) == 2 else e for e in v]
        return v

    @model_validator(mode="after")
    def _check(self) -> Experiment:
        _check_experiment(self)
        return self

    # derived values

    @property
    def n(self) -> int:
        """Joints of every arm of the team."""
        return self.arm.n

    def arm_of(self, i: int) -> Arm:
        """Agent i's arm."""
        return self.agent(i).arm or self.arm

    @property
    def samples(self) -> int:
        """S = T / dt, samples of the nominal trial."""
        return round(self.T / self.dt)

    @property
    def graph(self) -> Graph:
        return make_graph([a.id for a in self.agents], self.edges, self.leaders)

    def agent(self, i: int) -> AgentSpec:
        for a in self.agents:
            if a.id == i:
                return a
        raise KeyError(i)

    def gains_at(self, k: int) -> ImpedanceGains:
        return split(*self.impedance.at(k))

    def to_toml(self, files: dict[str, str] | None = None) -> str:
        """The experiment as TOML (it loads back to the same experiment); ``files`` maps
        model files' paths to the names to print instead (a results folder's copies)."""
        data = self.model_dump(mode="json", exclude_none=True)
        gains = data["gains"]
        if "P_final" not in gains and gains.get("P_ramp") == Gains.model_fields["P_ramp"].default:
            # no P_final: P is constant and P_ramp acts on nothing; its default is not printed
            # (it loads back the same). A P_ramp the user changed stays, so that it loads back too.
            del gains["P_ramp"]
        if files:
            for t in _arm_tables(data):
                for key in ("urdf", "mjcf"):
                    if t.get(key) in files:
                        t[key] = files[t[key]]
        return tomlout.dumps(data)

    def model_files(self) -> list[str]:
        """The paths of the URDF and MJCF files the arms name, each once."""
        seen: dict[str, None] = {}
        for t in _arm_tables(self.model_dump(mode="json", exclude_none=True)):
            for key in ("urdf", "mjcf"):
                if isinstance(t.get(key), str):
                    seen[t[key]] = None
        return list(seen)


def _check_experiment(e: Experiment) -> None:
    n = e.n
    for idx, a in enumerate(e.agents):
        if a.arm is not None and a.arm.n != n:
            raise ValueError(f"agents.{a.id}.arm has {a.arm.n} joints, the experiment's arm {n}: every arm of a "
                             f"team has the same joints (the law compares q_i with q_j)")
    if not (e.dt > 0 and math.isfinite(e.dt)):
        raise ValueError(f"dt = {e.dt}: the sample time must be > 0 (seconds), e.g. dt = 0.001")
    S = round(e.T / e.dt)
    if S < 1 or abs(S * e.dt - e.T) > 1e-9 * max(1.0, e.T):
        raise ValueError(
            f"T = {e.T} is not a whole number of samples of dt = {e.dt} "
            f"(T / dt = {e.T / e.dt!r}); choose T as a multiple of dt, e.g. T = {max(S, 1) * e.dt!r}"
        )

    def length(field: str, v: list[Any]) -> None:
        if len(v) != n:
            raise ValueError(f"{field} has {len(v)} entries; the arms have n = {n} joints, give {n}")

    for fld in ("reference", "interaction_force", "disturbance"):  # before the start, which needs them
        length(f"{fld}.joints", getattr(e, fld).joints)
    q0, q0d = e.reference.value(0.0, 0), e.reference.value(0.0, 1)
    for idx, a in enumerate(e.agents):
        length(f"agents.{a.id}.offset", a.offset)
        arm = e.arm_of(a.id)
        for j in range(n):
            start = q0[j] + a.offset[j]  # the aligned initial state (A3)
            if not arm.q_min[j] <= start <= arm.q_max[j] or abs(q0d[j]) > arm.qd_max[j]:
                raise ValueError(
                    f"agents.{a.id}: joint {j + 1} starts at q = {start:.6g} rad, q' = {q0d[j]:.6g} rad/s, outside "
                    f"its limits [{arm.q_min[j]:g}, {arm.q_max[j]:g}] rad, |q'| <= {arm.qd_max[j]:g} rad/s; "
                    f"widen agents.{a.id}.arm.q_min/q_max/qd_max or change the offset or the reference"
                )
        for fld in ("interaction_force", "disturbance"):
            sig = getattr(a, fld)
            if sig is not None:
                length(f"agents.{a.id}.{fld}.joints", sig.joints)
    for fld in ("M_d", "C_d", "K_d"):
        term = getattr(e.impedance, fld)
        length(f"impedance.{fld}.value", term.value)
        length(f"impedance.{fld}.per_k", term.per_k)
    if isinstance(e.gains.input_scale, list):
        length("gains.input_scale", e.gains.input_scale)
        if not all(x > 0 and math.isfinite(x) for x in e.gains.input_scale):
            raise ValueError(f"gains.input_scale = {e.gains.input_scale}: give values > 0 [kg m^2]")
    for fld in ("P", "P_final"):
        v = getattr(e.gains, fld)
        if isinstance(v, list):
            length(f"gains.{fld}", v)
        if v is not None and not all(x > 0 for x in _diag(v, n)):
            raise ValueError(f"gains.{fld} = {v}: P must be positive definite, give values > 0")
    e.graph  # raises GraphError naming the component without a leader
    for k in range(1, e.iterations + 1):
        try:
            split(*e.impedance.at(k))
        except ConfigError as err:
            raise ValueError(f"{err} (at iteration {k})") from None
    if e.bounds.alpha_min >= e.bounds.alpha_max:
        raise ValueError(
            f"bounds: alpha_min = {e.bounds.alpha_min} is not below alpha_max = {e.bounds.alpha_max}"
        )
    # the defaults that depend on the team's arms, resolved here: config show prints them
    urdf = any(e.arm_of(a.id).model == "urdf" for a in e.agents)
    f_q, loop_gain = urdf_defaults(e.dt) if urdf else (F_Q_TWO_LINK, LOOP_GAIN)
    if e.q_filter.f_q is None:
        object.__setattr__(e, "q_filter", QFilter(f_q=f_q))
    by_team = {"eta_sigma": ETA_SIGMA_URDF if urdf else ETA_SIGMA_TWO_LINK, "loop_gain": loop_gain,
               "loop_total": LOOP_TOTAL_URDF if urdf else LOOP_TOTAL_TWO_LINK,
               "start_line": START_LINE_URDF if urdf else START_LINE_TWO_LINK,
               "input_path": INPUT_PATH_URDF if urdf else "off"}
    omitted = {name: v for name, v in by_team.items() if getattr(e.gains, name) is None}
    if omitted:
        object.__setattr__(e, "gains", e.gains.model_copy(update=omitted))
    if 0 < e.gains.start_line and round(e.gains.start_line / e.dt) < 1:
        raise ValueError(
            f"gains.start_line = {e.gains.start_line} s is less than half a sample at dt = {e.dt} s: "
            f"give 0 (off) or at least {e.dt}"
        )
    if e.q_filter.f_q > 0 and not 2 * e.q_filter.f_q * e.dt < 1:
        raise ValueError(
            f"q_filter.f_q = {e.q_filter.f_q} Hz is at or above the Nyquist frequency "
            f"1/(2 dt) = {0.5 / e.dt} Hz; lower f_q or dt (f_q = 0 turns the filter off)"
        )
    why = tl.check(e.trial_length, e.T)
    if why:
        raise ValueError(f"trial_length: {why}")
    for a in e.agents:
        _check_damping(e, a)


# RK4 integrates x' = -lambda x stably for lambda dt below 2.785; the plant's damping must
# stay well inside it, the arm moving away from its start pose and its law's own loop beside it
DAMPING_BOUND = 1.0


def _check_damping(e: Experiment, a: AgentSpec) -> None:
    """Refuse a URDF arm whose joint damping the model plant's RK4 cannot integrate at dt."""
    arm = e.arm_of(a.id)
    if arm.model != "urdf" or arm.plant != "model" or arm.friction == "ignore":
        return
    from . import model_files
    from ..core import arms

    model = arms.UrdfModel(model_files.read(arm.urdf, "urdf"), _tuple(arm.joints), base=arm.base, tip=arm.tip,
                           armature=arm.armature)
    B = [float(b) for b in model.model.damping]
    if not any(B):
        return
    import numpy as np

    start = [x + y for x, y in zip(e.reference.value(0.0, 0), a.offset)]
    M = np.array(model.inertia_matrix(start))
    rate = float(np.max(np.abs(np.linalg.eigvals(np.linalg.solve(M, np.diag(B))))))  # [1/s]
    if rate * e.dt > DAMPING_BOUND:
        raise ValueError(
            f"agents.{a.id}.arm: the URDF's joint damping {B} N m s/rad, on this arm's inertia at its start pose, "
            f"decays a speed at {rate:.4g} /s: {rate * e.dt:.3g} per sample at dt = {e.dt:g} s, past what the model "
            f"plant's RK4 integrates (1); use dt <= {DAMPING_BOUND / rate:.3g} s, arm.friction = \"ignore\" "
            f"(the plant without the URDF's friction and damping), or arm.plant = \"mujoco\"")


# loading, with errors a person can act on


_EXPECTED = {"float_parsing": "a number", "float_type": "a number", "int_parsing": "a whole number",
             "int_type": "a whole number", "int_from_float": "a whole number", "bool_parsing": "true or false",
             "bool_type": "true or false", "list_type": "a list", "string_type": "a string", "dict_type": "a table",
             "model_type": "a table"}


def _branch(part: object) -> bool:
    """A part of a pydantic location that names a branch of a union ('float',
    'list[float]', "literal['unit','full']"), not a field."""
    return isinstance(part, str) and (part in ("float", "int", "str", "bool") or "[" in part)


def _message(item: dict) -> str:
    """One error in dilic's words: what was given, and what is expected."""
    kind, given = item["type"], item.get("input")
    shown = f"{given!r}" if isinstance(given, (str, int, float, bool)) and not isinstance(given, dict) else ""
    ctx = item.get("ctx") or {}
    if kind == "extra_forbidden":
        return f"unknown field '{item['loc'][-1]}'; remove it or check its spelling"
    if kind == "union_tag_invalid":
        return f"{item['msg']}; give kind = \"mixture\", \"fixed\", \"uniform\" or \"truncnormal\""
    if kind == "string_pattern_mismatch":
        m = re.fullmatch(r"\^\(([\w|]+)\)\$", str(ctx.get("pattern", "")))
        if m:
            return f"{shown} is not one of: {', '.join(m.group(1).split('|'))}"
    if kind == "literal_error":
        return f"{shown} is not one of: {ctx.get('expected', '')}".replace(" or ", ", ")
    if kind in _EXPECTED:
        return f"{shown} is not {_EXPECTED[kind]}" if shown else f"expected {_EXPECTED[kind]}"
    return item["msg"].removeprefix("Value error, ")


def _describe(err: ValidationError, data: dict[str, Any] | None = None) -> str:
    lines: list[str] = []
    unions: dict[str, list[dict]] = {}  # a value no branch of a union took: one line for all its branches
    agents = data.get("agents") if isinstance(data, dict) else None
    for item in err.errors():
        where = list(item["loc"])
        # an agent is named by its id, as --set addresses it: agents.<id>.offset
        if len(where) > 1 and where[0] == "agents" and isinstance(where[1], int) and isinstance(agents, list) \
                and where[1] < len(agents) and isinstance(agents[where[1]], dict) \
                and isinstance(agents[where[1]].get("id"), int):
            where[1] = agents[where[1]]["id"]
        branch = len(where) > 1 and _branch(where[-1]) and len(item["loc"]) == len(where)
        loc = ".".join(str(p) for p in (where[:-1] if branch else where))
        if branch:
            if loc not in unions:
                unions[loc] = []
                lines.append(loc)  # filled in below, in its place
            unions[loc].append(item)
        else:
            lines.append(f"{loc}: {_message(item)}" if loc else _message(item))
    for i, line in enumerate(lines):
        if line in unions:
            items = unions[line]
            given = items[0].get("input")
            wants = []
            for it in items:
                want = _EXPECTED.get(it["type"])
                if it["type"] == "literal_error":
                    want = "one of " + str((it.get("ctx") or {}).get("expected", "")).replace(" or ", ", ")
                if it["type"] == "list_type" and "list[float]" in str(it["loc"][-1]):
                    want = "a list of numbers"
                wants.append(want or it["msg"])
            shown = f"{given!r}" if isinstance(given, (str, int, float, bool)) else "this value"
            lines[i] = f"{line}: {shown} is not valid here; give {' or '.join(dict.fromkeys(wants))}"
    return "invalid configuration:\n  " + "\n  ".join(lines)


def parse(data: dict[str, Any]) -> Experiment:
    """An experiment from a dict (e.g. parsed TOML); raises :class:`ConfigError`."""
    try:
        return Experiment.model_validate(data)
    except ValidationError as err:
        raise ConfigError(_describe(err, data)) from None


# The rates of ALGORITHM.md section 5 where the default differs from them.
PAPER_RATES = {"eta_theta": 0.1, "eta_sigma": 0.1}


def load(path: str | Path | None = None, overrides: list[str] | None = None, *, exact: bool = False) -> Experiment:
    """The experiment of a TOML file (or the paper's with no file), with ``key=value`` overrides.

    ``exact``: the paper's law exactly as ALGORITHM.md states it, whatever the
    file says: no Q-filter (f_q = 0), a constant P (no ramp), none of the
    stabilisers of ``gains``, and the paper's rates where the file keeps the
    default's (a rate set to another value is kept: rates are parameters of the law).
    """
    data: dict[str, Any] = {}
    if path is not None:
        p = Path(path)
        try:
            data = tomllib.loads(p.read_text())
        except FileNotFoundError:
            raise ConfigError(f"{p}: no such configuration file") from None
        except IsADirectoryError:
            raise ConfigError(f"{p}: a folder, not an experiment file: give one .toml file "
                              f"(`dilic sweep` runs every file of a folder)") from None
        except PermissionError:
            raise ConfigError(f"{p}: not readable (permission denied)") from None
        except UnicodeDecodeError:
            raise ConfigError(f"{p}: not a text file (an experiment is a TOML file)") from None
        except tomllib.TOMLDecodeError as err:
            raise ConfigError(f"{p}: not valid TOML ({err})") from None
    else:
        data = Experiment().model_dump(mode="json", exclude_none=True)
    for item in overrides or []:
        apply_override(data, item)
    _resolve_files(data, Path(path).parent if path is not None else Path.cwd())
    if exact:
        gains = data.setdefault("gains", {})
        gains["P_final"] = gains.get("P", Gains().P)
        gains["P_ramp"] = 0
        gains["normalise"] = False
        gains["dt_ref"] = 0.0
        gains["loop_gain"] = 0.0
        gains["loop_total"] = 0.0
        gains["depth_ref"] = 0
        gains["loop_arm"] = 0.0
        gains["loop_inertia"] = False
        gains["revert"] = False
        gains["backoff"] = 1.0
        gains["estimate"] = False
        gains["hold_start"] = False
        gains["start_line"] = 0.0
        gains["hold_hops"] = 0
        gains["leader_sigma_r"] = 0.0
        gains["extend"] = False
        gains["input_scale"] = "unit"
        gains["input_path"] = "off"
        gains["theta0"] = "zero"
        for name, paper in PAPER_RATES.items():  # the paper's rates, unless the user chose others
            # (a default, printed in a results folder's config.toml, is not a choice)
            defaults = {getattr(Gains(), name)} | ({ETA_SIGMA_TWO_LINK, ETA_SIGMA_URDF} if name == "eta_sigma" else set())
            if gains.get(name, getattr(Gains(), name)) in defaults:
                gains[name] = paper
        data["q_filter"] = {"f_q": 0.0}
    return parse(data)


def _resolve_files(data: dict[str, Any], base: Path) -> None:
    """The arms' URDF and MJCF paths, relative to ``base`` (the configuration file's
    folder), made absolute in place: the experiment then means the same files from
    any working directory (and its saved config.toml too)."""
    from . import model_files

    for t in _arm_tables(data):
        for key in ("urdf", "mjcf"):
            if isinstance(t.get(key), str):
                t[key] = model_files.resolve(t[key], base)


def _arm_tables(data: dict[str, Any]) -> list[dict[str, Any]]:
    """The arm tables of an experiment's data: the team's, then each agent's own."""
    tables = [data.get("arm")] + [a.get("arm") for a in data.get("agents", []) if isinstance(a, dict)]
    return [t for t in tables if isinstance(t, dict)]


# Settings whose default changed the law when they came, by table: a results folder's
# config.toml (which holds every value in force) written before one of them lacks it,
# and its run ran with the value given here (the law before the setting). Read with
# today's default instead, a resumed run would go on with another law than it began.
ADDED_LATER = {"gains": {"start_line": 0.0, "input_path": "off", "loop_total": 0.0, "depth_ref": 0,
                         "loop_arm": 0.0, "hold_hops": 0}}


def load_text(text: str, base: Path) -> Experiment:
    """The experiment of a TOML text whose model files are relative to ``base`` (a
    results folder's config.toml, its files copied beside it), as the run ran: a
    setting of :data:`ADDED_LATER` it lacks (a folder written before it) takes the
    value of the law before it, not today's default."""
    data = tomllib.loads(text)
    _resolve_files(data, base)
    for table, fields in ADDED_LATER.items():
        t = data.setdefault(table, {})
        for name, before in fields.items():
            t.setdefault(name, before)
    return parse(data)


_INDEX = re.compile(r"^\d+$")


def apply_override(data: dict[str, Any], item: str) -> None:
    """Set ``dotted.path=value`` in ``data``; the value is read as TOML (a bare word as text).

    List entries are addressed by position (``edges.0=[1, 3]``), except the agents, by
    their id: ``agents.2.offset=[0.2, 0.3]`` is the agent with id 2.
    """
    if "=" not in item:
        raise ConfigError(f"--set {item!r}: expected FIELD=VALUE, e.g. --set gains.P=20")
    path, raw = item.split("=", 1)
    path = path.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    parts = path.split(".")
    node: Any = data
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = ".".join(parts[: depth + 1])
        if isinstance(node, list) and depth == 1 and parts[0] == "agents":
            ids = [a.get("id") for a in node if isinstance(a, dict)]
            if not _INDEX.match(part) or int(part) not in ids:
                raise ConfigError(f"--set {path}: no agent with id {part}; the agents are {ids} "
                                  f"(agents.<id> addresses an agent by its id)")
            part = ids.index(int(part))
        elif isinstance(node, list):
            if not _INDEX.match(part) or int(part) >= len(node):
                raise ConfigError(f"--set {path}: {where} is not an entry of a list of {len(node)}")
            part = int(part)
        elif not isinstance(node, dict):
            raise ConfigError(f"--set {path}: {'.'.join(parts[:depth])} is a value, not a table")
        if last:
            node[part] = value
        else:
            if isinstance(node, dict) and part not in node:
                node[part] = {}
            node = node[part]
