"""Arm models and plants: what the law knows of its arm, and the arm it drives.

Two objects per agent (``docs/plants.md`` says what each call must do):

- an :class:`ArmModel`, the controller's knowledge: n joints, p parameters, and
  the regressor Psi(q, q') (n, p) with C(q, q') q' + G(q) = Psi theta (the
  paper's property P2). The law learns theta; it never reads M(q).
- a :class:`Plant`, the arm itself: given the torque of sample s, it returns the
  measured (q, q') at t_{s+1}. A simulated plant integrates a model; a hardware
  adapter sends the torque and reads the encoders.

Models: ``two_link`` (the paper's, compiled in ``kernels``) and ``urdf`` (any
serial arm, through Pinocchio). Plants: ``model`` (the model's own dynamics,
RK4 over the step, as the paper) and ``mujoco`` (MuJoCo's physics, a plant that
is not the controller's model). Pinocchio and MuJoCo are imported only when an
arm needs them. No file is read here: the models come as text
(``dilic.agents.config.model_files`` finds and reads the files of a configuration).
"""

from __future__ import annotations

import functools
from typing import Protocol

import numpy as np

from ..errors import ConfigError
from . import chain, kernels, urdf

TWO_LINK_JOINTS = ("joint1", "joint2")


class ArmModel(Protocol):
    """What the law knows of its arm."""

    n: int  # joints
    p: int  # parameters: the length of theta
    joints: tuple[str, ...]  # joint names, in the order of q

    def regressor(self, q: np.ndarray, qd: np.ndarray, Psi: np.ndarray) -> None:
        """Write Psi(q, q') (n, p), with C(q, q') q' + G(q) = Psi theta, into ``Psi``."""


class Plant(Protocol):
    """The arm the agent drives, one sample at a time."""

    n: int

    def step(self, s: int, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, qn: np.ndarray, qdn: np.ndarray) -> None:
        """Apply ``tau`` (n,) [N m] over [t_s, t_{s+1}) and write the measured q [rad] and
        q' [rad/s] at t_{s+1} into ``qn`` and ``qdn``. (q, q') is the state measured at
        t_s (a simulated plant integrates from it; a hardware adapter may ignore it).

        A plant may also have ``prepare(q, qd)``: bring the arm to the next trial's start
        (q, q') before that trial starts. The agent calls it before it joins the team and
        after each trial, before its report. What it raises is kept, not raised there:
        the next trial ends at its sample 0 as an error naming it (``Stepper.prepare``)."""


# the paper's two-link arm (compiled)


class TwoLinkModel:
    """The paper's planar 2-link arm (ALGORITHM.md section 2); theta = [b, m lc + m l, m lc]."""

    n, p, joints = 2, 3, TWO_LINK_JOINTS

    def __init__(self, g: float, theta: list[float] | None = None) -> None:
        self.g = g
        self.theta = np.array(theta if theta is not None else [np.nan] * 3)

    def regressor(self, q, qd, Psi) -> None:
        kernels.two_link_regressor(self.g, q, qd, Psi)


class TwoLinkPlant:
    """The paper's arm integrated by RK4 over the step (the same compiled code as the
    fused per-sample kernel, so the same bits)."""

    n = 2

    def __init__(self, constants: np.ndarray, dt: float, tab: np.ndarray) -> None:
        self.arm, self.dt, self.tab = constants, dt, tab

    def step(self, s, q, qd, tau, qn, qdn) -> None:
        kernels.two_link_rk4(self.arm, self.dt, s, q, qd, tau, self.tab, qn, qdn)


def two_link_constants(arm) -> np.ndarray:
    """(6,) a, b, m l^2, (m lc + m l) g, m lc g, g of a ``two_link`` arm, for the kernels."""
    a = arm
    return np.array([a.m * a.lc * a.lc + a.I, a.m * a.l * a.lc, a.m * a.l * a.l, (a.m * a.lc + a.m * a.l) * a.g,
                     a.m * a.lc * a.g, a.g])


# any serial arm, from a URDF (Pinocchio)


def _pinocchio():
    try:
        import pinocchio
    except ImportError:
        raise ConfigError("arm.model = \"urdf\" needs Pinocchio: pip install pin (make install brings it)") from None
    return pinocchio


@functools.lru_cache(maxsize=32)
def _urdf_model(text: str, joints: tuple[str, ...] | None, base: str | None = None, tip: str | None = None):
    """The Pinocchio model of the arm in a URDF's text (:func:`urdf.arm_urdf`: the
    subtree of ``base``, its joints ``joints`` or those up to ``tip``, the others
    locked at 0), its joint names and its base columns (:func:`base_columns`); raises
    ConfigError naming what is wrong. Gravity is the world's -z seen from the base
    link, at the file's other joints' 0. Cached: a configuration is validated, and
    each agent's slice made, from the same text."""
    pin = _pinocchio()
    arm = urdf.arm_urdf(text, joints, base, tip)
    model = _build(pin, arm.text)
    names = tuple(model.names[i] for i in range(1, model.njoints))
    if joints is not None and names != tuple(joints):
        raise ConfigError(f"arm.joints: list them in the order of the URDF's tree, from the base outwards: "
                          f"{list(names)}")
    if base is not None:
        full = _build(pin, text)
        data = full.createData()
        pin.framesForwardKinematics(full, data, pin.neutral(full))
        rot = data.oMf[full.getFrameId(base, pin.BODY)].rotation
        model.gravity.linear = rot.T @ full.gravity.linear
    return model, names, base_columns(model, pin)


def _build(pin, text: str):
    try:
        return pin.buildModelFromXML(text)
    except (RuntimeError, ValueError) as err:
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        raise ConfigError(f"arm.urdf: Pinocchio cannot build the arm from the URDF ({first}); check its links' "
                          f"<inertial> and its joints' <axis> and <limit>") from None


def base_columns(model, pin, samples: int = 64, seed: int = 0) -> tuple[list[int], np.ndarray]:
    """The columns of Pinocchio's joint-torque regressor (at q'' = 0: C q' + G only) that
    form a set of identifiable base parameters, and the matrix beta with which the
    others are combinations of them: Y_dep = Y_base beta at every (q, q').

    The full regressor has 10 columns per link (m, m c, the inertia tensor), most of
    which never act on C q' + G, or act only together; with them the law would learn
    a theta whose entries mean nothing alone and drift along the null space. Column
    selection by QR with pivoting on regressors stacked at random states, as in
    base-parameter identification (Gautier and Khalil)."""
    from scipy import linalg

    rng = np.random.default_rng(seed)
    n = model.nv
    data = model.createData()
    lo = np.where(np.isfinite(model.lowerPositionLimit), model.lowerPositionLimit, -np.pi)
    hi = np.where(np.isfinite(model.upperPositionLimit), model.upperPositionLimit, np.pi)
    Y = np.vstack([pin.computeJointTorqueRegressor(model, data, rng.uniform(lo, hi), rng.uniform(-2, 2, n),
                                                   np.zeros(n)).copy() for _ in range(samples)])
    scale = np.abs(Y).max(axis=0)
    _, R, perm = linalg.qr(Y, mode="economic", pivoting=True)
    d = np.abs(np.diag(R))
    rank = int(np.sum(d > 1e-9 * d[0])) if d.size and d[0] > 0 else 0
    cols = sorted(int(c) for c in perm[:rank])
    dep = [c for c in range(Y.shape[1]) if c not in cols and scale[c] > 0]
    beta = np.zeros((len(cols), Y.shape[1]))
    if dep:
        sol = linalg.lstsq(Y[:, cols], Y[:, dep])[0]
        beta[:, dep] = sol
    for k, c in enumerate(cols):
        beta[k, c] = 1.0
    return cols, beta


class UrdfModel:
    """A serial arm from a URDF, through Pinocchio: its regressor of C q' + G reduced to
    base parameters (:func:`base_columns`); ``theta`` is the URDF's own value of them."""

    def __init__(self, text: str, joints: tuple[str, ...] | None = None, columns: list[int] | None = None,
                 column_scale: list[float] | None = None, base: str | None = None, tip: str | None = None,
                 damping: bool = True, armature: list[float] | None = None) -> None:
        pin = _pinocchio()
        self._pin = pin
        self.model, self.joints, (cols, beta) = _urdf_model(text, joints, base, tip)
        if armature:  # the reflected motor inertia: on M's diagonal (crba, aba, rnea; not in the regressor)
            self.model = pin.Model(self.model)  # a copy: the cached model stays the file's
            self.model.armature[:] = np.asarray(armature, dtype=np.float64)
        self.data = self.model.createData()
        self.n = self.model.nv
        self.columns = np.array(columns if columns is not None else cols, dtype=np.int64)
        self.p = len(self.columns)
        pi = np.concatenate([self.model.inertias[i].toDynamicParameters() for i in range(1, self.model.njoints)])
        # the law's theta: the base parameters times their column scales
        self.scale = np.array(column_scale if column_scale else [1.0] * self.p, dtype=np.float64)
        self._inv = 1.0 / self.scale
        theta = beta @ pi if columns is None or list(columns) == cols else np.full(self.p, np.nan)
        self.theta = theta * self.scale
        self._zero = np.zeros(self.n)
        # the compiled chain (agents/core/chain.py): the regressor and the plant's ABA
        # (``damping``: the plant applies the URDF's joint damping; arm.friction = "ignore" turns it off)
        self.chain = chain.chain_arrays(self.model).packed
        if not damping:
            self.chain[0, chain._DAMPED] = 0.0
        self.work = chain.chain_work(self.chain)

    def regressor(self, q, qd, Psi) -> None:
        chain.regressor_columns(self.chain, q, qd, self.columns, self._inv, Psi, self.work)

    def column_scale(self, D, samples: int = 256, seed: int = 1) -> list[float]:
        """Scales for the regressor's columns such that each column of D^-1 Psi has an rms
        of 10 sqrt(n / p) over random states: each row of the law's regressor then has
        a norm of about 10, as the paper's (g cos q terms), whatever the arm's link
        sizes, and the learning rate eta_theta means the same on every arm. ``D``: the
        input scale's diagonal (n,), or a full (n, n) one."""
        rng = np.random.default_rng(seed)
        lo, hi, _ = self.limits()
        D = np.asarray(D, dtype=np.float64)
        acc = np.zeros(self.p)
        for _ in range(samples):
            Y = self._pin.computeJointTorqueRegressor(self.model, self.data, rng.uniform(lo, hi),
                                                      rng.uniform(-1, 1, self.n), self._zero)[:, self.columns]
            seen = np.linalg.solve(D, Y) if D.ndim == 2 else Y * (1.0 / D)[:, None]
            acc += (seen ** 2).sum(axis=0)
        rms = np.sqrt(acc / samples)
        target = 10.0 * np.sqrt(self.n / self.p)
        return [float(r / target) if r > 0 else 1.0 for r in rms]

    def inertia_array(self, q) -> np.ndarray:
        """M(q) [kg m^2] (n, n) array, symmetric (CRBA fills its upper triangle)."""
        M = self._pin.crba(self.model, self.data, np.asarray(q, dtype=np.float64))
        return np.triu(M) + np.triu(M, 1).T

    def inertia_matrix(self, q: list[float]) -> list[list[float]]:
        """M(q) [kg m^2] (n, n), symmetric: :meth:`inertia_array` as lists."""
        return [[float(x) for x in row] for row in self.inertia_array(q)]

    def gravity(self, q: list[float]) -> list[float]:
        """G(q) [N m] (n,)."""
        return [float(x) for x in self._pin.computeGeneralizedGravity(self.model, self.data,
                                                                      np.asarray(q, dtype=np.float64))]

    def limits(self) -> tuple[list[float], list[float], list[float]]:
        """q_min, q_max [rad] and speed limits [rad/s] of the URDF (its own where finite
        and given, else -pi, pi and 10 rad/s)."""
        m = self.model
        lo = [float(x) if np.isfinite(x) else -np.pi for x in m.lowerPositionLimit]
        hi = [float(x) if np.isfinite(x) else np.pi for x in m.upperPositionLimit]
        v = [float(x) if np.isfinite(x) and x > 0 else 10.0 for x in m.velocityLimit]
        return lo, hi, v


class UrdfPlant:
    """A URDF arm's own dynamics, RK4 over the step with tau held, its accelerations
    from the articulated-body algorithm, and the net external torque at t, t + dt/2
    and t + dt (the same scheme as the paper's arm); compiled (``chain.chain_rk4``),
    the team engine's step too."""

    def __init__(self, model: UrdfModel, dt: float, tab: np.ndarray) -> None:
        self.n, self.dt, self.tab = model.n, dt, tab
        self.chain, self.work = model.chain, chain.chain_work(model.chain)

    def step(self, s, q, qd, tau, qn, qdn) -> None:
        chain.chain_rk4(self.chain, self.dt, s, q, qd, tau, self.tab, qn, qdn, self.work)


# MuJoCo as the plant


def _mujoco():
    try:
        import mujoco
    except ImportError:
        raise ConfigError("arm.plant = \"mujoco\" needs MuJoCo: pip install mujoco (make install brings it)") from None
    return mujoco


def _mujoco_model(text: str, joints: tuple[str, ...]):
    mujoco = _mujoco()
    try:
        model = mujoco.MjModel.from_xml_string(text)
    except ValueError as err:
        raise ConfigError(f"arm.mjcf: not a model MuJoCo can load ({str(err).strip()})") from None
    names = tuple(model.joint(i).name for i in range(model.njnt))
    if names != joints:
        raise ConfigError(f"arm.mjcf: the MuJoCo model's joints {list(names)} are not the arm's {list(joints)} "
                          f"(same names, same order, no other joint)")
    if model.nq != len(joints) or model.nv != len(joints):
        raise ConfigError(f"arm.mjcf: joints {list(joints)} must be hinges or slides (one position and one "
                          f"speed each); the model has nq = {model.nq}, nv = {model.nv}")
    return model


@functools.lru_cache(maxsize=32)
def check_mujoco(text: str, joints: tuple[str, ...]) -> None:
    """Refuse a MuJoCo model that cannot be this arm's plant (ConfigError)."""
    _mujoco_model(text, joints)


class MujocoPlant:
    """MuJoCo's physics as the plant: the model's own integrator (``<option integrator>``)
    at timestep dt, the torque and the net external torque at t_s applied as joint
    forces (``qfrc_applied``) held over the step."""

    def __init__(self, text: str, joints: tuple[str, ...], dt: float, tab: np.ndarray) -> None:
        mujoco = _mujoco()
        self._step = mujoco.mj_step
        self.model = m = _mujoco_model(text, joints)
        m.opt.timestep = dt
        self.data = d = mujoco.MjData(m)
        self.n, self.tab = len(joints), tab
        # views of MjData's own buffers, taken once (each attribute access makes a new one)
        self._qpos, self._qvel, self._qfrc = d.qpos, d.qvel, d.qfrc_applied

    def step(self, s, q, qd, tau, qn, qdn) -> None:
        kernels.mujoco_in(q, qd, tau, self.tab[2 * s, 1], self._qpos, self._qvel, self._qfrc)
        self._step(self.model, self.data)
        kernels.mujoco_out(self._qpos, self._qvel, qn, qdn)


# what an agent builds from its slice


def params(arm) -> int:
    """p, the length of theta, of an arm slice (``protocol.messages.ArmSlice``)."""
    return TwoLinkModel.p if arm.model == "two_link" else len(arm.columns)


def _two_link(arm):
    from .plant import TwoLink

    return TwoLink(m=arm.m, l=arm.l, lc=arm.lc, I=arm.I, g=arm.g)


def urdf_model(arm) -> UrdfModel:
    """The model of a ``urdf`` arm slice (``protocol.messages.ArmSlice``), its columns and scales."""
    return UrdfModel(arm.urdf, tuple(arm.joints) if arm.joints else None, columns=list(arm.columns),
                     column_scale=list(arm.column_scale), base=arm.base or None, tip=arm.tip or None,
                     damping=arm.friction != "ignore", armature=list(arm.armature) or None)


def inertia_function(arm, model=None):
    """q -> M(q) (n, n) array [kg m^2] of an arm slice's model (``model``: its built
    UrdfModel, else built here): the input scale along a path (``gains.input_path``),
    the same numbers as :func:`inertia_matrix`."""
    if arm.model == "two_link":
        return lambda q: np.array(inertia_matrix(arm, list(q)), dtype=np.float64)
    return (model if model is not None else urdf_model(arm)).inertia_array


def inertia_matrix(arm, q: list[float]) -> list[list[float]]:
    """M(q) [kg m^2] (n, n) of an arm slice's model at pose ``q`` (``gains.input_scale``
    "full", and its diagonal for "inertia")."""
    if arm.model == "two_link":
        from .plant import mass_matrix

        return [list(map(float, row)) for row in mass_matrix(_two_link(arm), list(q))]
    return urdf_model(arm).inertia_matrix(q)


def gravity(arm, q: list[float]) -> list[float]:
    """G(q) [N m] (n,) of an arm slice's model at pose ``q``."""
    if arm.model == "two_link":
        from .plant import gravity as two_link_gravity

        return [float(x) for x in two_link_gravity(_two_link(arm), list(q))]
    return urdf_model(arm).gravity(q)


def build(arm, dt: float, tab: np.ndarray) -> tuple[ArmModel, Plant]:
    """The model and the plant of an arm slice (``protocol.messages.ArmSlice``), with the
    net external torque ``tab`` (2S+1, 2, n) of the agent's tables."""
    if arm.model == "two_link":
        model = TwoLinkModel(arm.g, _two_link(arm).theta)
        plant = TwoLinkPlant(two_link_constants(arm), dt, tab)
    else:
        model = urdf_model(arm)
        plant = UrdfPlant(model, dt, tab)
    if arm.plant == "mujoco":
        plant = MujocoPlant(arm.mjcf, model.joints, dt, tab)
    elif arm.plant == "adapter":
        plant = adapter_plant(arm.adapter, model.joints, dt, np.ascontiguousarray(tab[:, 1]))
    return model, plant


def adapter_plant(spec: str, joints: tuple[str, ...], dt: float, net: np.ndarray) -> Plant:
    """Your plant: ``factory(joints, dt, net)`` of ``spec`` = "module:factory", imported here
    (on the agent's host). ``net`` (2S+1, n) is the simulated net external torque
    d - tau_e at t_h = h dt / 2 (a simulated plant applies it; a real arm feels its own)."""
    import importlib

    module, _, name = spec.partition(":")
    try:
        factory = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        raise ConfigError(f"arm.adapter = {spec!r}: cannot import it on this host ({err}); install the module "
                          f"that holds the adapter, or check its name") from None
    plant = factory(joints, dt, net)
    if getattr(plant, "n", None) != len(joints) or not callable(getattr(plant, "step", None)):
        raise ConfigError(f"arm.adapter = {spec!r}: its factory returned {type(plant).__name__}, not a plant "
                          f"with n = {len(joints)} and step(s, q, qd, tau, qn, qdn) (docs/plants.md)")
    return plant
