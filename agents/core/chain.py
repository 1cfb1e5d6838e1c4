"""Compiled rigid-body dynamics of a kinematic tree of 1-dof joints (a URDF arm).

What ``arms.UrdfModel`` and ``arms.UrdfPlant`` ask of Pinocchio every sample,
compiled (numba, no fastmath), called from Python with a few array arguments,
allocating nothing:

- :func:`regressor_columns`: the law's Psi, selected and scaled columns of the
  joint-torque regressor at q'' = 0 (C(q, q') q' + G(q) = Y pi), no full Y formed;
- :func:`joint_torque_regressor`: the whole regressor Y(q, q', q'') (n, 10 n),
  Pinocchio's ``computeJointTorqueRegressor`` column for column;
- :func:`rnea`: inverse dynamics, Pinocchio's ``rnea``;
- :func:`aba`: forward dynamics, Pinocchio's ``aba``;
- :func:`chain_rk4`: ``UrdfPlant.step``, RK4 over a sample with four ABAs.

Nothing here imports Pinocchio or reads a file: :func:`chain_arrays` reads a
Pinocchio ``Model`` (duck-typed) into numpy arrays, :func:`pack` lays them out
for the kernels (:func:`is_planar` says which kernels it chose), :func:`chain_work`
makes the kernels' scratch.

Conventions (Pinocchio's, so that the numbers compare entry by entry)
---------------------------------------------------------------------
Joints are numbered i = 1..n as in Pinocchio (0 is the universe); joint i moves
coordinate i - 1 (nq = nv = n: 1-dof joints only, checked) and its parent
lambda(i) < i (a tree; a serial arm has lambda(i) = i - 1). Body i is all that
is rigidly attached to joint i: Pinocchio merges into it the links hung on it
by fixed joints, and those locked by ``buildReducedModel``; links fixed to the
universe are in no column of the regressor.

The placement of joint i in its parent's frame is liMi(q) = P_i X_J(q_i), with
P_i = (R_i, p_i) = ``model.jointPlacements[i]`` (R_i maps joint-i coordinates
into the parent's, p_i is joint i's origin in the parent's coordinates) and X_J
a rotation by q about the unit ``axis`` (revolute) or a translation by q along
it (prismatic). Spatial vectors are (linear; angular) about a frame's origin;
S_i = (0; axis) (revolute) or (axis; 0) (prismatic) in joint i's frame. A
body's parameters, about its joint frame's origin, are Pinocchio's
``Inertia.toDynamicParameters()``:

    pi_i = [m, m c_x, m c_y, m c_z, Ixx, Ixy, Iyy, Ixz, Iyz, Izz]

(I about the origin, not the centre of mass); Y's columns 10 (i - 1) .. 10 i - 1
are body i's, in that order, and tau = Y pi with the pi_i stacked. Units SI
(m, kg, s, rad, N, N m).

Pinocchio and the URDF's joint parameters (Pinocchio 3 / 4, checked in
tests/test_chain.py): ``model.armature`` adds to M's diagonal, in ``rnea``
(+ armature q''), ``crba`` and ``aba`` alike, and is reproduced here; the
regressor has no column for it (Y pi = rnea only where armature q'' = 0).
The URDF's ``damping`` is the plant's own (:func:`chain_rk4` applies it, -damping q'
in each stage's torque; the dynamics algorithms leave it out, as Pinocchio's do).
``damping``, ``friction``, ``rotorInertia`` and ``rotorGearRatio`` change none
of those results; :func:`chain_arrays` exposes them and nothing here uses them.

Algorithms (Featherstone, *Rigid Body Dynamics Algorithms*, 2008)
-----------------------------------------------------------------
3x3 rotations and 3-vectors throughout, no 6x6 matrix formed. A motion (v; w)
of a parent, seen in the child: (R^T (v - p x w); R^T w); a child's force
(f; t), seen in the parent: (R f; R t + p x R f).

*RNEA* (ch. 5), in each body's frame: v_i = X v_lambda + S_i q'_i,
a_i = X a_lambda + S_i q''_i + v_i x S_i q'_i, a_0 = -g (gravity as an
acceleration of the base); f_i = I_i a_i + v_i x* I_i v_i; backwards
tau_i = S_i . f_i, f_lambda += X^* f_i.

*The regressor*, the body regressors projected backwards: f_i is linear in pi_i,
f_i = Yb(v_i, a_i) pi_i, and tau_j = sum over the bodies i that joint j carries
of S_j . jX_i^* f_i, so Y[j, body i] = (iX_j S_j)^T Yb_i for j an ancestor of i
or i itself (0 otherwise). Rather than move the 6 x 10 Yb_i up the tree, the
forward pass carries each ancestor's S_j into body i's frame (one motion
transform per pair; n (n + 1) / 2 pairs for a serial arm; :func:`regressor_columns`
uses each as it reaches the body, in registers), and the ten entries s . Yb_i
come in closed form: with s = (s_l; s_w), v_i = (v; w), a_i = (a; x)
and a' = a + w x v (the classical acceleration of the origin),

    m: s_l . a'     m c: s_l x x + (s_l x w) x w + a' x s_w
    I: s_w^T I x + (s_w x w)^T I w, read entry by entry.

*ABA* (ch. 7), in the universe frame about a reference point near the arm (the
mean of its joints' origins at q = 0), where the articulated inertias of the
children add to their parent's with no transform: pass 1 (oMi, S_i, v_i, the
bias acceleration c_i = v_i x S_i q'_i, each body's inertia I_i moved to the
universe frame, p_i = v_i x* I_i v_i, I^A_i = I_i); pass 2 backwards
(U = I^A S, D = S . U + armature, u = tau_i - S . p_i; the parent gets
I^A - U U^T / D and p_i + I^a c_i + U u / D); pass 3 (a' = a_lambda + c_i,
q''_i = (u - U . a') / D, a_i = a' + S_i q''_i). Chosen by measurement over the
same algorithm in local frames (the articulated inertia moved to each parent as
three rotated and shifted 3x3 blocks: ~15-20 % slower for the Panda) and over
CRBA + RNEA bias + Featherstone's LTDL factorisation (~12 % slower for the
Panda, ~6 % faster for 3 joints, where the planar kernels serve anyway).

*Planar chains* (all joints revolute, all axes parallel: the 3-link example,
any planar arm): the bodies move in planes normal to the axes, and the same
three algorithms run on 3-vectors (v_x, v_y, w) of that plane, exactly (only m,
the first moment's projection on the plane and the inertia about the axis act
on the torques). :func:`pack` detects them; the regressor's entries are mapped
back to Pinocchio's 10 columns of each body.

Arithmetic: IEEE, in the order written (no fastmath, no FMA contraction): every
call gives the same bits. The results agree with Pinocchio's to rounding
(~1e-16 to 1e-14 of their norm), not bit for bit.

Array layouts (float64, C-contiguous, unless said)
--------------------------------------------------
    chain  (n + 1, CHAIN_COLS)   ChainArrays.packed, what the kernels read; row 0:
                       [-1, -1, g (3), reference point (3), planar flag, planar
                       gravity (2), planar origin (2)], row i (joint i): [parent, type
                       code, R_i (9, row-major), p_i (3), axis (3), pi_i (10),
                       armature, planar constants (18)]
    work   (n + 9, work_cols(n)) scratch (:func:`chain_work`): one per caller and
                       thread (the kernels release the GIL)
    q, qd, qdd, tau (n,)         [rad or m], [rad/s or m/s], [rad/s^2 or m/s^2], [N m or N]
    Y (n, 10 n); Psi (n, p); cols (p,) int64, distinct, in [0, 10 n); inv (p,)
    tab    (2S+1, 2, n)          per half-sample t_h = h dt / 2: the measured tau_e and
                       the plant's net external torque (``kernels``)
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit

from . import kernels
from ..errors import ConfigError

# IEEE arithmetic in the written order, numpy's division by zero, machine code cached
_JIT = kernels._JIT

# joint type codes: revolute, prismatic; about/along x, y, z (either sign) or any axis
REV_X, REV_Y, REV_Z, REV, PRI_X, PRI_Y, PRI_Z, PRI = range(8)
_SHORTNAMES = {"JointModelRX": REV_X, "JointModelRY": REV_Y, "JointModelRZ": REV_Z,
               "JointModelRevoluteUnaligned": REV, "JointModelPX": PRI_X, "JointModelPY": PRI_Y,
               "JointModelPZ": PRI_Z, "JointModelPrismaticUnaligned": PRI}
_AXES = {REV_X: (1.0, 0.0, 0.0), REV_Y: (0.0, 1.0, 0.0), REV_Z: (0.0, 0.0, 1.0),
         PRI_X: (1.0, 0.0, 0.0), PRI_Y: (0.0, 1.0, 0.0), PRI_Z: (0.0, 0.0, 1.0)}

# columns of the packed chain. Row 0: gravity, the reference point of the universe-frame ABA
_GRAV, _REF = 2, 5
# row i: parent, type, R_i (9), p_i (3), axis (3), pi_i (10), armature
_PAR, _TYP, _ROT, _POS, _AX, _PI, _ARM = 0, 1, 2, 11, 14, 17, 27
# a planar chain. Row 0: the flag, gravity in the plane (2), the universe's origin in the plane
# seen from the reference point (2). Row i: the sign of the axis along the normal, the joint's
# offset in the plane d_i (2), the body's first moment in the plane g_i (2), its inertia about
# the normal J_i, the projection P_i (2 x 3, body frame -> plane) and the factors
# (nx^2, 2 nx ny, ny^2, 2 nx nz, 2 ny nz, nz^2) of the normal n in the body frame
_PLANAR, _PG, _PX0 = 8, 9, 11
_QSIG, _QD, _QG, _QJ, _QP, _QNN = 28, 29, 31, 33, 34, 40
# the plant's viscous joint friction (the URDF's <dynamics damping>) [N m s/rad]: row i, and
# row 0's flag that some joint has it (chain_rk4 only: the dynamics algorithms leave it out)
_DAMP, _DAMPED = 46, 15
CHAIN_COLS = 47

# columns of the work array, row i (joint i; row 0 the universe), spatial chains
_R, _P = 0, 9  # liMi (local algorithms) or oMi (ABA): rotation (9, row-major), translation (3)
_V, _A, _F = 12, 18, 24  # velocity, acceleration (ABA passes 1-2: the bias acceleration c_i), force
_IA = 30  # articulated inertia [[A, B], [B^T, C]]: A (sym: 00 01 02 11 12 22), B (9), C (sym)
_U, _DINV, _UU = 51, 57, 58  # U = I^A S (6), 1 / D, u
_SC = 59  # sin q_i, cos q_i
_MAP = 61  # regressor_columns: k + 1 for Psi's column k of body i's parameter r at _MAP + r, or 0
_S = 61  # ABA: S_i in the universe frame (6), in the columns of _MAP
_AN = 71  # the regressor: the subspace of ancestor j in body i's frame, at _AN + 6 j
# planar chains: Theta_i, its sin and cos, x_i (2), S_i (3), v, a, f (3 each), I^A (sym 3x3), U (3), 1/D, u
_WT, _WS, _WC, _WX, _WS3, _WV, _WA, _WF, _WI, _WU, _WDI, _WUU = 0, 1, 2, 3, 5, 8, 11, 14, 17, 23, 26, 27
# rows n + 1 .. n + 7: chain_rk4's stage state, torque and accelerations (qs, vs, us, a1..a4)


def work_cols(n: int) -> int:
    """The width of the work array of a chain of n joints."""
    return _AN + 6 * (n + 1)


class ChainArrays(NamedTuple):
    """A chain's numbers as :func:`chain_arrays` reads them from a Pinocchio model;
    index k is joint k + 1. The kernels read ``packed`` only (:func:`pack` of the
    fields above it); the joint parameters after ``gravity`` are exposed, and only
    ``armature`` is used."""

    parents: np.ndarray  # (n,) int64: the parent joint of joint k + 1 (0: the universe)
    types: np.ndarray  # (n,) int64: REV_X .. PRI from Pinocchio's joint model (RX .. PrismaticUnaligned)
    axes: np.ndarray  # (n, 3): the unit joint axis in the joint's frame
    rotations: np.ndarray  # (n, 3, 3): jointPlacements[k + 1].rotation (joint frame -> parent frame)
    translations: np.ndarray  # (n, 3) [m]: jointPlacements[k + 1].translation, in the parent's frame
    inertias: np.ndarray  # (n, 10) [kg, kg m, kg m^2]: toDynamicParameters(), about the joint frame's origin
    gravity: np.ndarray  # (3,) [m/s^2]: model.gravity.linear
    armature: np.ndarray  # (n,) [kg m^2 or kg]: on M's diagonal in Pinocchio's rnea, crba, aba (and here)
    damping: np.ndarray  # (n,) [N m s/rad]: the URDF's <dynamics damping>
    friction: np.ndarray  # (n,) [N m]: the URDF's <dynamics friction>
    rotor_inertia: np.ndarray  # (n,): model.rotorInertia
    rotor_gear_ratio: np.ndarray  # (n,): model.rotorGearRatio
    effort_limit: np.ndarray  # (n,) [N m or N]: model.effortLimit
    velocity_limit: np.ndarray  # (n,) [rad/s or m/s]: model.velocityLimit
    lower_position_limit: np.ndarray  # (n,) [rad or m]
    upper_position_limit: np.ndarray  # (n,) [rad or m]
    packed: np.ndarray  # (n + 1, CHAIN_COLS): the kernels' chain (module docstring)

    @property
    def n(self) -> int:
        return int(self.parents.shape[0])


def _vector(x, n: int, name: str) -> np.ndarray:
    a = np.ascontiguousarray(np.asarray(x, dtype=np.float64).reshape(-1))
    if a.shape != (n,):
        raise ConfigError(f"chain: model.{name} has {a.shape[0]} entries for {n} joints")
    return a


def chain_arrays(model) -> ChainArrays:
    """The chain of a Pinocchio ``Model``, read (not imported): its ``njoints``, ``nq``,
    ``nv``, ``names``, ``parents``, ``joints[i]`` (``shortname()``, ``idx_q``, ``idx_v``,
    ``extract().axis``), ``jointPlacements``, ``inertias[i].toDynamicParameters()``,
    ``gravity`` and the joint parameter vectors. Raises ConfigError for a joint that is
    not a 1-dof revolute or prismatic joint (a continuous joint, nq = 2, among them)."""
    nj = int(model.njoints)
    n = nj - 1
    if n < 1 or int(model.nq) != n or int(model.nv) != n:
        raise ConfigError(f"chain: the model must have 1-dof joints only (njoints {nj}, nq {model.nq}, "
                          f"nv {model.nv})")
    parents = np.empty(n, dtype=np.int64)
    types = np.empty(n, dtype=np.int64)
    axes = np.empty((n, 3))
    rotations = np.empty((n, 3, 3))
    translations = np.empty((n, 3))
    inertias = np.empty((n, 10))
    for k in range(n):
        i = k + 1
        joint = model.joints[i]
        name = joint.shortname()
        if name not in _SHORTNAMES or joint.nq != 1 or joint.nv != 1:
            raise ConfigError(f"chain: joint {model.names[i]!r} is a {name}; only 1-dof revolute and prismatic "
                              f"joints are supported")
        if joint.idx_q != k or joint.idx_v != k:
            raise ConfigError(f"chain: joint {model.names[i]!r} moves coordinate {joint.idx_v}, not {k}")
        types[k] = t = _SHORTNAMES[name]
        if t in _AXES:
            axes[k] = _AXES[t]
        else:
            a = np.asarray(joint.extract().axis, dtype=np.float64)
            axes[k] = a / np.linalg.norm(a)
        parents[k] = int(model.parents[i])
        if not 0 <= parents[k] < i:
            raise ConfigError(f"chain: joint {model.names[i]!r}'s parent {parents[k]} does not come before it")
        placement = model.jointPlacements[i]
        rotations[k] = placement.rotation
        translations[k] = placement.translation
        inertias[k] = np.asarray(model.inertias[i].toDynamicParameters(), dtype=np.float64)
    if np.any(np.asarray(model.gravity.angular) != 0.0):
        raise ConfigError("chain: the model's gravity has an angular part")
    gravity = np.array(model.gravity.linear, dtype=np.float64)
    armature = _vector(model.armature, n, "armature")
    return ChainArrays(parents, types, axes, rotations, translations, inertias, gravity, armature,
                       _vector(model.damping, n, "damping"), _vector(model.friction, n, "friction"),
                       _vector(model.rotorInertia, n, "rotorInertia"),
                       _vector(model.rotorGearRatio, n, "rotorGearRatio"),
                       _vector(model.effortLimit, n, "effortLimit"), _vector(model.velocityLimit, n, "velocityLimit"),
                       _vector(model.lowerPositionLimit, n, "lowerPositionLimit"),
                       _vector(model.upperPositionLimit, n, "upperPositionLimit"),
                       pack(parents, types, axes, rotations, translations, inertias, gravity, armature,
                            damping=_vector(model.damping, n, "damping")))


def pack(parents, types, axes, rotations, translations, inertias, gravity, armature,
         planar: bool = True, damping=None) -> np.ndarray:
    """The kernels' chain (n + 1, CHAIN_COLS) from the arrays of :class:`ChainArrays`
    (layout: module docstring). A joint "unaligned" about +-x, y or z gets that axis'
    code (its sign kept in ``axes``); a planar chain is flagged for the planar
    kernels unless ``planar`` is False."""
    n = len(parents)
    C = np.zeros((n + 1, CHAIN_COLS))
    C[0, _PAR] = C[0, _TYP] = -1.0
    C[0, _GRAV:_GRAV + 3] = gravity
    # the placements at q = 0 in the universe frame, and the reference point: the joints'
    # origins' mean (short lever arms keep the rounding of the universe-frame inertias small)
    R0 = np.zeros((n + 1, 3, 3))
    R0[0] = np.eye(3)
    p0 = np.zeros((n + 1, 3))
    for k in range(n):
        lam = int(parents[k])
        R0[k + 1] = R0[lam] @ rotations[k]
        p0[k + 1] = p0[lam] + R0[lam] @ translations[k]
    C[0, _REF:_REF + 3] = p0[1:].mean(axis=0)
    for k in range(n):
        i = k + 1
        t = int(types[k])
        nonzero = [c for c in range(3) if axes[k][c] != 0.0]
        if t in (REV, PRI) and len(nonzero) == 1 and abs(axes[k][nonzero[0]]) == 1.0:
            t = (REV_X if t == REV else PRI_X) + nonzero[0]
        C[i, _PAR] = parents[k]
        C[i, _TYP] = t
        C[i, _ROT:_ROT + 9] = np.asarray(rotations[k]).reshape(9)
        C[i, _POS:_POS + 3] = translations[k]
        C[i, _AX:_AX + 3] = axes[k]
        C[i, _PI:_PI + 10] = inertias[k]
        C[i, _ARM] = armature[k]
    if damping is not None and np.any(np.asarray(damping) != 0.0):
        C[0, _DAMPED] = 1.0
        C[1:, _DAMP] = damping
    if planar:
        _pack_planar(C, parents, types, axes, translations, inertias, gravity, R0)
    return C


def _pack_planar(C, parents, types, axes, translations, inertias, gravity, R0) -> None:
    # Every joint revolute and every axis parallel, at q = 0 (hence at every q, the rotations
    # about them keeping them), to one unit normal N: the bodies move in the plane normal to N,
    # in its basis (e1, e2, N). Body i turns by Theta_i = Theta_lam + sigma_i q_i (sigma_i = +-1
    # its axis along N), so that its in-plane quantities are constants of the body rotated by
    # Theta_i: the joint's offset d_i = B R0_lam p_i, the first moment g_i = B R0_i h_i, and
    # its inertia about N, J_i = n_i^T I_i n_i (n_i = R0_i^T N, B = [e1 e2]^T).
    n = len(parents)
    if any(int(t) not in (REV_X, REV_Y, REV_Z, REV) for t in types):
        return
    z = [R0[k + 1] @ axes[k] for k in range(n)]
    N = z[0] / np.linalg.norm(z[0])
    if any(np.linalg.norm(np.cross(N, zk)) > 1e-15 for zk in z):
        return
    e1 = np.cross(N, np.eye(3)[int(np.argmin(np.abs(N)))])
    e1 /= np.linalg.norm(e1)
    B = np.array([e1, np.cross(N, e1)])
    C[0, _PLANAR] = 1.0
    C[0, _PG:_PG + 2] = B @ gravity
    C[0, _PX0:_PX0 + 2] = -(B @ C[0, _REF:_REF + 3])
    for k in range(n):
        i, lam = k + 1, int(parents[k])
        P = B @ R0[i]
        ni = R0[i].T @ N
        nn = np.array([ni[0] * ni[0], 2.0 * ni[0] * ni[1], ni[1] * ni[1], 2.0 * ni[0] * ni[2], 2.0 * ni[1] * ni[2],
                       ni[2] * ni[2]])
        C[i, _QSIG] = 1.0 if float(z[k] @ N) > 0.0 else -1.0
        C[i, _QD:_QD + 2] = B @ (R0[lam] @ translations[k])
        C[i, _QG:_QG + 2] = P @ inertias[k][1:4]
        C[i, _QJ] = float(nn @ inertias[k][4:10])
        C[i, _QP:_QP + 6] = P.reshape(6)
        C[i, _QNN:_QNN + 6] = nn


def is_planar(chain: ChainArrays | np.ndarray) -> bool:
    """Whether the kernels take a chain (its ChainArrays or packed array) for planar."""
    return bool((chain.packed if isinstance(chain, ChainArrays) else chain)[0, _PLANAR] != 0.0)


def chain_work(chain: ChainArrays | np.ndarray) -> np.ndarray:
    """Zeroed scratch (n + 9, work_cols(n)) for the kernels of a chain (its
    ChainArrays or its packed array): one per caller and thread."""
    n = (chain.packed if isinstance(chain, ChainArrays) else chain).shape[0] - 1
    return np.zeros((n + 9, work_cols(n)))


# spatial algebra on scalars: the helpers taking the arrays are inlined by numba, the scalar ones
# by LLVM (their tuples stay in registers)


@njit(**_JIT)
def _cross(a0, a1, a2, b0, b1, b2):
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


@njit(inline="always", **_JIT)
def _placement(C, i, qi, s, c):
    # liMi(q) of joint i, the placement times the joint's motion: (R row-major 9, p 3);
    # s, c = sin q_i, cos q_i of a revolute joint
    t = C[i, _TYP]
    r00, r01, r02 = C[i, _ROT], C[i, _ROT + 1], C[i, _ROT + 2]
    r10, r11, r12 = C[i, _ROT + 3], C[i, _ROT + 4], C[i, _ROT + 5]
    r20, r21, r22 = C[i, _ROT + 6], C[i, _ROT + 7], C[i, _ROT + 8]
    p0, p1, p2 = C[i, _POS], C[i, _POS + 1], C[i, _POS + 2]
    if t >= PRI_X:  # a translation by q along the axis: R_i, p_i + R_i a q
        a0, a1, a2 = C[i, _AX] * qi, C[i, _AX + 1] * qi, C[i, _AX + 2] * qi
        return (r00, r01, r02, r10, r11, r12, r20, r21, r22, p0 + (r00 * a0 + r01 * a1 + r02 * a2),
                p1 + (r10 * a0 + r11 * a1 + r12 * a2), p2 + (r20 * a0 + r21 * a1 + r22 * a2))
    # about +-x, y or z: R_i times the elementary rotation, by -q about the negative axis
    if t == REV_Z:  # R_i Rz(q): columns (R0 c + R1 s, R1 c - R0 s, R2)
        s = s * C[i, _AX + 2]
        return (r00 * c + r01 * s, r01 * c - r00 * s, r02, r10 * c + r11 * s, r11 * c - r10 * s, r12,
                r20 * c + r21 * s, r21 * c - r20 * s, r22, p0, p1, p2)
    if t == REV_Y:  # R_i Ry(q): (R0 c - R2 s, R1, R0 s + R2 c)
        s = s * C[i, _AX + 1]
        return (r00 * c - r02 * s, r01, r00 * s + r02 * c, r10 * c - r12 * s, r11, r10 * s + r12 * c,
                r20 * c - r22 * s, r21, r20 * s + r22 * c, p0, p1, p2)
    if t == REV_X:  # R_i Rx(q): (R0, R1 c + R2 s, R2 c - R1 s)
        s = s * C[i, _AX]
        return (r00, r01 * c + r02 * s, r02 * c - r01 * s, r10, r11 * c + r12 * s, r12 * c - r11 * s,
                r20, r21 * c + r22 * s, r22 * c - r21 * s, p0, p1, p2)
    # any axis a (Rodrigues): R_i (c I + s [a]x + (1 - c) a a^T)
    a0, a1, a2 = C[i, _AX], C[i, _AX + 1], C[i, _AX + 2]
    u = 1.0 - c
    j00, j01, j02 = c + a0 * a0 * u, a0 * a1 * u - a2 * s, a0 * a2 * u + a1 * s
    j10, j11, j12 = a0 * a1 * u + a2 * s, c + a1 * a1 * u, a1 * a2 * u - a0 * s
    j20, j21, j22 = a0 * a2 * u - a1 * s, a1 * a2 * u + a0 * s, c + a2 * a2 * u
    return (r00 * j00 + r01 * j10 + r02 * j20, r00 * j01 + r01 * j11 + r02 * j21, r00 * j02 + r01 * j12 + r02 * j22,
            r10 * j00 + r11 * j10 + r12 * j20, r10 * j01 + r11 * j11 + r12 * j21, r10 * j02 + r11 * j12 + r12 * j22,
            r20 * j00 + r21 * j10 + r22 * j20, r20 * j01 + r21 * j11 + r22 * j21, r20 * j02 + r21 * j12 + r22 * j22,
            p0, p1, p2)


@njit(inline="always", **_JIT)
def _joint(C, W, i, qi):
    # liMi(q) of joint i into W[i, _R:_R + 12] (W[i, _SC:_SC + 2] holding sin q_i, cos q_i)
    (W[i, 0], W[i, 1], W[i, 2], W[i, 3], W[i, 4], W[i, 5], W[i, 6], W[i, 7], W[i, 8], W[i, 9], W[i, 10],
     W[i, 11]) = _placement(C, i, qi, W[i, _SC], W[i, _SC + 1])


@njit(inline="always", **_JIT)
def _sincos(C, q, W):
    # sin and cos of every revolute joint's q into W[i, _SC:_SC + 2], in a loop of their own (a
    # call to libm in the middle of the kinematics would spill every register around it)
    for i in range(1, C.shape[0]):
        if C[i, _TYP] < PRI_X:
            x = q[i - 1]
            W[i, _SC] = math.sin(x)
            W[i, _SC + 1] = math.cos(x)


@njit(**_JIT)
def _motion_in(r00, r01, r02, r10, r11, r12, r20, r21, r22, p0, p1, p2, x0, x1, x2, y0, y1, y2):
    # a motion (x linear; y angular) of a parent, seen in the child placed at (R, p): R^T (x - p x y), R^T y
    t0 = x0 - (p1 * y2 - p2 * y1)
    t1 = x1 - (p2 * y0 - p0 * y2)
    t2 = x2 - (p0 * y1 - p1 * y0)
    return (r00 * t0 + r10 * t1 + r20 * t2, r01 * t0 + r11 * t1 + r21 * t2, r02 * t0 + r12 * t1 + r22 * t2,
            r00 * y0 + r10 * y1 + r20 * y2, r01 * y0 + r11 * y1 + r21 * y2, r02 * y0 + r12 * y1 + r22 * y2)


@njit(inline="always", **_JIT)
def _to_child(W, i, x0, x1, x2, y0, y1, y2):
    # a motion of joint i's parent, seen in frame i (liMi in W[i])
    return _motion_in(W[i, 0], W[i, 1], W[i, 2], W[i, 3], W[i, 4], W[i, 5], W[i, 6], W[i, 7], W[i, 8], W[i, _P],
                      W[i, _P + 1], W[i, _P + 2], x0, x1, x2, y0, y1, y2)


@njit(inline="always", **_JIT)
def _force_to_parent(W, i, f0, f1, f2, t0, t1, t2):
    # a force (f; t) of body i, seen in its parent's frame: (R f; R t + p x R f)
    r00, r01, r02 = W[i, 0], W[i, 1], W[i, 2]
    r10, r11, r12 = W[i, 3], W[i, 4], W[i, 5]
    r20, r21, r22 = W[i, 6], W[i, 7], W[i, 8]
    p0, p1, p2 = W[i, _P], W[i, _P + 1], W[i, _P + 2]
    g0 = r00 * f0 + r01 * f1 + r02 * f2
    g1 = r10 * f0 + r11 * f1 + r12 * f2
    g2 = r20 * f0 + r21 * f1 + r22 * f2
    u0, u1, u2 = _cross(p0, p1, p2, g0, g1, g2)
    return (g0, g1, g2, r00 * t0 + r01 * t1 + r02 * t2 + u0, r10 * t0 + r11 * t1 + r12 * t2 + u1,
            r20 * t0 + r21 * t1 + r22 * t2 + u2)


@njit(inline="always", **_JIT)
def _subspace(C, i):
    # S_i = (0; axis) for a revolute joint, (axis; 0) for a prismatic one
    a0, a1, a2 = C[i, _AX], C[i, _AX + 1], C[i, _AX + 2]
    if C[i, _TYP] < PRI_X:
        return 0.0, 0.0, 0.0, a0, a1, a2
    return a0, a1, a2, 0.0, 0.0, 0.0


@njit(inline="always", **_JIT)
def _set_root(C, W):
    # the universe: at rest, accelerating at -g (gravity as a base acceleration)
    for c in range(6):
        W[0, _V + c] = 0.0
        W[0, _A + c] = 0.0
    W[0, _A], W[0, _A + 1], W[0, _A + 2] = -C[0, _GRAV], -C[0, _GRAV + 1], -C[0, _GRAV + 2]


@njit(inline="always", **_JIT)
def _forward(C, q, qd, qdd, use_qdd, ancestors, W):
    # RNEA's forward pass: liMi, v_i, a_i into W (a_i without S q'' unless use_qdd);
    # with ``ancestors``, the subspaces of joint i's ancestors-or-self in frame i
    n = C.shape[0] - 1
    _set_root(C, W)
    _sincos(C, q, W)
    for i in range(1, n + 1):
        lam = int(C[i, _PAR])
        _joint(C, W, i, q[i - 1])
        v0, v1, v2, w0, w1, w2 = _to_child(W, i, W[lam, _V], W[lam, _V + 1], W[lam, _V + 2], W[lam, _V + 3],
                                           W[lam, _V + 4], W[lam, _V + 5])
        b0, b1, b2, e0, e1, e2 = _to_child(W, i, W[lam, _A], W[lam, _A + 1], W[lam, _A + 2], W[lam, _A + 3],
                                           W[lam, _A + 4], W[lam, _A + 5])
        s0, s1, s2, s3, s4, s5 = _subspace(C, i)
        qdi = qd[i - 1]
        u0, u1, u2, u3, u4, u5 = s0 * qdi, s1 * qdi, s2 * qdi, s3 * qdi, s4 * qdi, s5 * qdi  # S q'
        v0, v1, v2, w0, w1, w2 = v0 + u0, v1 + u1, v2 + u2, w0 + u3, w1 + u4, w2 + u5
        # v x S q' = (w x u_l + v_l x u_w; w x u_w)
        c0, c1, c2 = _cross(w0, w1, w2, u0, u1, u2)
        d0, d1, d2 = _cross(v0, v1, v2, u3, u4, u5)
        k0, k1, k2 = _cross(w0, w1, w2, u3, u4, u5)
        b0, b1, b2, e0, e1, e2 = b0 + (c0 + d0), b1 + (c1 + d1), b2 + (c2 + d2), e0 + k0, e1 + k1, e2 + k2
        if use_qdd:
            x = qdd[i - 1]
            b0, b1, b2, e0, e1, e2 = b0 + s0 * x, b1 + s1 * x, b2 + s2 * x, e0 + s3 * x, e1 + s4 * x, e2 + s5 * x
        W[i, _V], W[i, _V + 1], W[i, _V + 2], W[i, _V + 3], W[i, _V + 4], W[i, _V + 5] = v0, v1, v2, w0, w1, w2
        W[i, _A], W[i, _A + 1], W[i, _A + 2], W[i, _A + 3], W[i, _A + 4], W[i, _A + 5] = b0, b1, b2, e0, e1, e2
        if ancestors:
            o = _AN + 6 * i
            W[i, o], W[i, o + 1], W[i, o + 2], W[i, o + 3], W[i, o + 4], W[i, o + 5] = s0, s1, s2, s3, s4, s5
            j = lam
            while j > 0:
                o = _AN + 6 * j
                (W[i, o], W[i, o + 1], W[i, o + 2], W[i, o + 3], W[i, o + 4],
                 W[i, o + 5]) = _to_child(W, i, W[lam, o], W[lam, o + 1], W[lam, o + 2], W[lam, o + 3],
                                          W[lam, o + 4], W[lam, o + 5])
                j = int(C[j, _PAR])


# the regressor


@njit(inline="always", **_JIT)
def _body_coefficients(W, i, o):
    # s . Yb_i (10,) for s = W[i, o:o + 6] (an ancestor's subspace in frame i), with v_i, a_i
    v0, v1, v2, w0, w1, w2 = W[i, _V], W[i, _V + 1], W[i, _V + 2], W[i, _V + 3], W[i, _V + 4], W[i, _V + 5]
    c0, c1, c2 = _cross(w0, w1, w2, v0, v1, v2)
    return _coefficients(W[i, o], W[i, o + 1], W[i, o + 2], W[i, o + 3], W[i, o + 4], W[i, o + 5], w0, w1, w2,
                         W[i, _A] + c0, W[i, _A + 1] + c1, W[i, _A + 2] + c2, W[i, _A + 3], W[i, _A + 4],
                         W[i, _A + 5])


@njit(**_JIT)
def _coefficients(sl0, sl1, sl2, sw0, sw1, sw2, w0, w1, w2, ap0, ap1, ap2, x0, x1, x2):
    # s . Yb (10,) for s = (s_l; s_w) and a body turning at w, its origin's classical acceleration
    # a' = a_l + w x v_l, its angular acceleration x
    cm = sl0 * ap0 + sl1 * ap1 + sl2 * ap2
    h0, h1, h2 = _cross(sl0, sl1, sl2, x0, x1, x2)
    t0, t1, t2 = _cross(sl0, sl1, sl2, w0, w1, w2)
    g0, g1, g2 = _cross(t0, t1, t2, w0, w1, w2)
    k0, k1, k2 = _cross(ap0, ap1, ap2, sw0, sw1, sw2)
    y0, y1, y2 = _cross(sw0, sw1, sw2, w0, w1, w2)
    # s_w^T I a_w + y^T I w, I = [[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]]
    cxx = sw0 * x0 + y0 * w0
    cxy = (sw0 * x1 + sw1 * x0) + (y0 * w1 + y1 * w0)
    cyy = sw1 * x1 + y1 * w1
    cxz = (sw0 * x2 + sw2 * x0) + (y0 * w2 + y2 * w0)
    cyz = (sw1 * x2 + sw2 * x1) + (y1 * w2 + y2 * w1)
    czz = sw2 * x2 + y2 * w2
    return cm, h0 + g0 + k0, h1 + g1 + k1, h2 + g2 + k2, cxx, cxy, cyy, cxz, cyz, czz


# inverse dynamics


@njit(inline="always", **_JIT)
def _inertia_times(C, i, v0, v1, v2, w0, w1, w2):
    # I_i (v; w) from pi_i: (m v - h x w; I_o w + h x v)
    m, h0, h1, h2 = C[i, _PI], C[i, _PI + 1], C[i, _PI + 2], C[i, _PI + 3]
    ixx, ixy, iyy, ixz, iyz, izz = (C[i, _PI + 4], C[i, _PI + 5], C[i, _PI + 6], C[i, _PI + 7], C[i, _PI + 8],
                                    C[i, _PI + 9])
    a0, a1, a2 = _cross(w0, w1, w2, h0, h1, h2)
    b0, b1, b2 = _cross(h0, h1, h2, v0, v1, v2)
    return (m * v0 + a0, m * v1 + a1, m * v2 + a2, (ixx * w0 + ixy * w1 + ixz * w2) + b0,
            (ixy * w0 + iyy * w1 + iyz * w2) + b1, (ixz * w0 + iyz * w1 + izz * w2) + b2)


@njit(**_JIT)
def _cross_force(v0, v1, v2, w0, w1, w2, f0, f1, f2, t0, t1, t2):
    # (v; w) x* (f; t) = (w x f; w x t + v x f)
    a0, a1, a2 = _cross(w0, w1, w2, f0, f1, f2)
    b0, b1, b2 = _cross(w0, w1, w2, t0, t1, t2)
    c0, c1, c2 = _cross(v0, v1, v2, f0, f1, f2)
    return a0, a1, a2, b0 + c0, b1 + c1, b2 + c2


@njit(**_JIT)
def rnea(chain, q, qd, qdd, tau, work):
    """Pinocchio's ``rnea`` (n,) [N m or N] into ``tau``: M(q) q'' + C(q, q') q' + G(q),
    plus armature q'' (as Pinocchio)."""
    if chain[0, _PLANAR] != 0.0:
        _planar_rnea(chain, q, qd, qdd, tau, work)
        return
    n = chain.shape[0] - 1
    W = work
    _forward(chain, q, qd, qdd, True, False, W)
    for i in range(1, n + 1):
        v0, v1, v2, w0, w1, w2 = W[i, _V], W[i, _V + 1], W[i, _V + 2], W[i, _V + 3], W[i, _V + 4], W[i, _V + 5]
        f0, f1, f2, t0, t1, t2 = _inertia_times(chain, i, W[i, _A], W[i, _A + 1], W[i, _A + 2], W[i, _A + 3],
                                                W[i, _A + 4], W[i, _A + 5])
        g0, g1, g2, u0, u1, u2 = _inertia_times(chain, i, v0, v1, v2, w0, w1, w2)
        g0, g1, g2, u0, u1, u2 = _cross_force(v0, v1, v2, w0, w1, w2, g0, g1, g2, u0, u1, u2)
        W[i, _F], W[i, _F + 1], W[i, _F + 2] = f0 + g0, f1 + g1, f2 + g2
        W[i, _F + 3], W[i, _F + 4], W[i, _F + 5] = t0 + u0, t1 + u1, t2 + u2
    for i in range(n, 0, -1):
        s0, s1, s2, s3, s4, s5 = _subspace(chain, i)
        f0, f1, f2, t0, t1, t2 = W[i, _F], W[i, _F + 1], W[i, _F + 2], W[i, _F + 3], W[i, _F + 4], W[i, _F + 5]
        tau[i - 1] = (s0 * f0 + s1 * f1 + s2 * f2) + (s3 * t0 + s4 * t1 + s5 * t2) + chain[i, _ARM] * qdd[i - 1]
        lam = int(chain[i, _PAR])
        if lam > 0:
            g0, g1, g2, u0, u1, u2 = _force_to_parent(W, i, f0, f1, f2, t0, t1, t2)
            W[lam, _F] += g0
            W[lam, _F + 1] += g1
            W[lam, _F + 2] += g2
            W[lam, _F + 3] += u0
            W[lam, _F + 4] += u1
            W[lam, _F + 5] += u2


# forward dynamics: ABA in the universe frame


@njit(**_JIT)
def _rot_sym(r00, r01, r02, r10, r11, r12, r20, r21, r22, s00, s01, s02, s11, s12, s22):
    # R S R^T of a symmetric S (00 01 02 11 12 22)
    t00 = s00 * r00 + s01 * r01 + s02 * r02  # T = S R^T
    t01 = s00 * r10 + s01 * r11 + s02 * r12
    t02 = s00 * r20 + s01 * r21 + s02 * r22
    t10 = s01 * r00 + s11 * r01 + s12 * r02
    t11 = s01 * r10 + s11 * r11 + s12 * r12
    t12 = s01 * r20 + s11 * r21 + s12 * r22
    t20 = s02 * r00 + s12 * r01 + s22 * r02
    t21 = s02 * r10 + s12 * r11 + s22 * r12
    t22 = s02 * r20 + s12 * r21 + s22 * r22
    return (r00 * t00 + r01 * t10 + r02 * t20, r00 * t01 + r01 * t11 + r02 * t21, r00 * t02 + r01 * t12 + r02 * t22,
            r10 * t01 + r11 * t11 + r12 * t21, r10 * t02 + r11 * t12 + r12 * t22, r20 * t02 + r21 * t12 + r22 * t22)


@njit(inline="always", **_JIT)
def _world_kinematics(C, q, qd, W):
    # ABA pass 1, the serial part: oMi, S_i, v_i and the bias acceleration c_i = v_i x S_i q'_i
    # (in _A), all in the universe frame about the reference point (C[0, _REF:_REF + 3])
    n = C.shape[0] - 1
    _set_root(C, W)
    _sincos(C, q, W)
    W[0, 0], W[0, 1], W[0, 2], W[0, 3], W[0, 4], W[0, 5], W[0, 6], W[0, 7], W[0, 8] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0,
                                                                                     0.0, 0.0, 1.0)
    W[0, 9], W[0, 10], W[0, 11] = -C[0, _REF], -C[0, _REF + 1], -C[0, _REF + 2]
    for i in range(1, n + 1):
        lam = int(C[i, _PAR])
        t = C[i, _TYP]
        r00, r01, r02, r10, r11, r12, r20, r21, r22, p0, p1, p2 = _placement(C, i, q[i - 1], W[i, _SC],
                                                                              W[i, _SC + 1])
        if lam == 0:  # oM0 = (I, -ref)
            o00, o01, o02, o10, o11, o12, o20, o21, o22 = r00, r01, r02, r10, r11, r12, r20, r21, r22
            P0, P1, P2 = W[0, 9] + p0, W[0, 10] + p1, W[0, 11] + p2
        else:  # oMi = oMlam liMi
            l00, l01, l02 = W[lam, 0], W[lam, 1], W[lam, 2]
            l10, l11, l12 = W[lam, 3], W[lam, 4], W[lam, 5]
            l20, l21, l22 = W[lam, 6], W[lam, 7], W[lam, 8]
            o00 = l00 * r00 + l01 * r10 + l02 * r20
            o01 = l00 * r01 + l01 * r11 + l02 * r21
            o02 = l00 * r02 + l01 * r12 + l02 * r22
            o10 = l10 * r00 + l11 * r10 + l12 * r20
            o11 = l10 * r01 + l11 * r11 + l12 * r21
            o12 = l10 * r02 + l11 * r12 + l12 * r22
            o20 = l20 * r00 + l21 * r10 + l22 * r20
            o21 = l20 * r01 + l21 * r11 + l22 * r21
            o22 = l20 * r02 + l21 * r12 + l22 * r22
            P0 = W[lam, 9] + (l00 * p0 + l01 * p1 + l02 * p2)
            P1 = W[lam, 10] + (l10 * p0 + l11 * p1 + l12 * p2)
            P2 = W[lam, 11] + (l20 * p0 + l21 * p1 + l22 * p2)
        W[i, 0], W[i, 1], W[i, 2], W[i, 3], W[i, 4], W[i, 5], W[i, 6], W[i, 7], W[i, 8] = (o00, o01, o02, o10, o11,
                                                                                         o12, o20, o21, o22)
        W[i, 9], W[i, 10], W[i, 11] = P0, P1, P2
        # the axis in the universe frame: a column of oMi (times the axis' sign) or oMi a
        if t == REV_Z or t == PRI_Z:
            x = C[i, _AX + 2]
            z0, z1, z2 = o02 * x, o12 * x, o22 * x
        elif t == REV_Y or t == PRI_Y:
            x = C[i, _AX + 1]
            z0, z1, z2 = o01 * x, o11 * x, o21 * x
        elif t == REV_X or t == PRI_X:
            x = C[i, _AX]
            z0, z1, z2 = o00 * x, o10 * x, o20 * x
        else:
            x0, x1, x2 = C[i, _AX], C[i, _AX + 1], C[i, _AX + 2]
            z0 = o00 * x0 + o01 * x1 + o02 * x2
            z1 = o10 * x0 + o11 * x1 + o12 * x2
            z2 = o20 * x0 + o21 * x1 + o22 * x2
        if t < PRI_X:  # S = (p x z; z): the rotation's velocity at the reference point
            s0, s1, s2 = _cross(P0, P1, P2, z0, z1, z2)
            s3, s4, s5 = z0, z1, z2
        else:
            s0, s1, s2, s3, s4, s5 = z0, z1, z2, 0.0, 0.0, 0.0
        W[i, _S], W[i, _S + 1], W[i, _S + 2], W[i, _S + 3], W[i, _S + 4], W[i, _S + 5] = s0, s1, s2, s3, s4, s5
        qdi = qd[i - 1]
        u0, u1, u2, u3, u4, u5 = s0 * qdi, s1 * qdi, s2 * qdi, s3 * qdi, s4 * qdi, s5 * qdi
        if lam == 0:  # v = S q', c = v x S q' = 0
            W[i, _V], W[i, _V + 1], W[i, _V + 2], W[i, _V + 3], W[i, _V + 4], W[i, _V + 5] = u0, u1, u2, u3, u4, u5
            W[i, _A], W[i, _A + 1], W[i, _A + 2], W[i, _A + 3], W[i, _A + 4], W[i, _A + 5] = (0.0, 0.0, 0.0, 0.0,
                                                                                             0.0, 0.0)
        else:
            v0, v1, v2 = W[lam, _V] + u0, W[lam, _V + 1] + u1, W[lam, _V + 2] + u2
            w0, w1, w2 = W[lam, _V + 3] + u3, W[lam, _V + 4] + u4, W[lam, _V + 5] + u5
            c0, c1, c2 = _cross(w0, w1, w2, u0, u1, u2)
            d0, d1, d2 = _cross(v0, v1, v2, u3, u4, u5)
            k0, k1, k2 = _cross(w0, w1, w2, u3, u4, u5)
            W[i, _V], W[i, _V + 1], W[i, _V + 2], W[i, _V + 3], W[i, _V + 4], W[i, _V + 5] = v0, v1, v2, w0, w1, w2
            W[i, _A], W[i, _A + 1], W[i, _A + 2] = c0 + d0, c1 + d1, c2 + d2
            W[i, _A + 3], W[i, _A + 4], W[i, _A + 5] = k0, k1, k2


@njit(inline="always", **_JIT)
def _world_inertia(C, W, i):
    # body i's inertia in the universe frame about the reference point, from oMi = (R, p):
    # m, h = R h_i + m p, and I = R I_i R^T - (p h'^T + h' p^T) - m p p^T + (2 h'.p + m p.p) 1
    # (h' = R h_i), the parallel-axis theorem written for the first moment
    o00, o01, o02, o10, o11, o12, o20, o21, o22 = (W[i, 0], W[i, 1], W[i, 2], W[i, 3], W[i, 4], W[i, 5], W[i, 6],
                                                   W[i, 7], W[i, 8])
    P0, P1, P2 = W[i, 9], W[i, 10], W[i, 11]
    m, g0, g1, g2 = C[i, _PI], C[i, _PI + 1], C[i, _PI + 2], C[i, _PI + 3]
    e0 = o00 * g0 + o01 * g1 + o02 * g2
    e1 = o10 * g0 + o11 * g1 + o12 * g2
    e2 = o20 * g0 + o21 * g1 + o22 * g2
    I00, I01, I02, I11, I12, I22 = _rot_sym(o00, o01, o02, o10, o11, o12, o20, o21, o22, C[i, _PI + 4],
                                            C[i, _PI + 5], C[i, _PI + 7], C[i, _PI + 6], C[i, _PI + 8], C[i, _PI + 9])
    mp0, mp1, mp2 = m * P0, m * P1, m * P2
    dd = 2.0 * (e0 * P0 + e1 * P1 + e2 * P2) + (mp0 * P0 + mp1 * P1 + mp2 * P2)
    I00 = I00 - (P0 * e0 + e0 * P0) - mp0 * P0 + dd
    I01 = I01 - (P0 * e1 + e0 * P1) - mp0 * P1
    I02 = I02 - (P0 * e2 + e0 * P2) - mp0 * P2
    I11 = I11 - (P1 * e1 + e1 * P1) - mp1 * P1 + dd
    I12 = I12 - (P1 * e2 + e1 * P2) - mp1 * P2
    I22 = I22 - (P2 * e2 + e2 * P2) - mp2 * P2 + dd
    return m, e0 + mp0, e1 + mp1, e2 + mp2, I00, I01, I02, I11, I12, I22


@njit(inline="always", **_JIT)
def _aba(C, q, qd, tau, qdd, W):
    # the articulated-body algorithm in the universe frame (module docstring)
    n = C.shape[0] - 1
    _world_kinematics(C, q, qd, W)
    # pass 1, the bodies: I^A_i = I_i, p_i = v_i x* I_i v_i (independent of each other: a loop of
    # its own, which the processor overlaps)
    for i in range(1, n + 1):
        m, h0, h1, h2, I00, I01, I02, I11, I12, I22 = _world_inertia(C, W, i)
        o = _IA
        W[i, o], W[i, o + 1], W[i, o + 2], W[i, o + 3], W[i, o + 4], W[i, o + 5] = m, 0.0, 0.0, m, 0.0, m
        W[i, o + 6], W[i, o + 7], W[i, o + 8] = 0.0, h2, -h1  # B = -[h]x
        W[i, o + 9], W[i, o + 10], W[i, o + 11] = -h2, 0.0, h0
        W[i, o + 12], W[i, o + 13], W[i, o + 14] = h1, -h0, 0.0
        W[i, o + 15], W[i, o + 16], W[i, o + 17] = I00, I01, I02
        W[i, o + 18], W[i, o + 19], W[i, o + 20] = I11, I12, I22
        v0, v1, v2, w0, w1, w2 = W[i, _V], W[i, _V + 1], W[i, _V + 2], W[i, _V + 3], W[i, _V + 4], W[i, _V + 5]
        # I v = (m v - h x w; I w + h x v)
        a0, a1, a2 = _cross(w0, w1, w2, h0, h1, h2)
        b0, b1, b2 = _cross(h0, h1, h2, v0, v1, v2)
        f0, f1, f2 = m * v0 + a0, m * v1 + a1, m * v2 + a2
        t0 = (I00 * w0 + I01 * w1 + I02 * w2) + b0
        t1 = (I01 * w0 + I11 * w1 + I12 * w2) + b1
        t2 = (I02 * w0 + I12 * w1 + I22 * w2) + b2
        (W[i, _F], W[i, _F + 1], W[i, _F + 2], W[i, _F + 3], W[i, _F + 4],
         W[i, _F + 5]) = _cross_force(v0, v1, v2, w0, w1, w2, f0, f1, f2, t0, t1, t2)
    # pass 2, backwards: U = I^A S, D, u; the parent gets I^A - U U^T / D and p + I^a c + U u / D,
    # with no transform (one frame for all)
    for i in range(n, 0, -1):
        o = _IA
        a00, a01, a02, a11, a12, a22 = W[i, o], W[i, o + 1], W[i, o + 2], W[i, o + 3], W[i, o + 4], W[i, o + 5]
        b00, b01, b02 = W[i, o + 6], W[i, o + 7], W[i, o + 8]
        b10, b11, b12 = W[i, o + 9], W[i, o + 10], W[i, o + 11]
        b20, b21, b22 = W[i, o + 12], W[i, o + 13], W[i, o + 14]
        c00, c01, c02 = W[i, o + 15], W[i, o + 16], W[i, o + 17]
        c11, c12, c22 = W[i, o + 18], W[i, o + 19], W[i, o + 20]
        f0, f1, f2, t0, t1, t2 = W[i, _F], W[i, _F + 1], W[i, _F + 2], W[i, _F + 3], W[i, _F + 4], W[i, _F + 5]
        s0, s1, s2, s3, s4, s5 = W[i, _S], W[i, _S + 1], W[i, _S + 2], W[i, _S + 3], W[i, _S + 4], W[i, _S + 5]
        # U = (A s_l + B s_w; B^T s_l + C s_w)
        U0 = (a00 * s0 + a01 * s1 + a02 * s2) + (b00 * s3 + b01 * s4 + b02 * s5)
        U1 = (a01 * s0 + a11 * s1 + a12 * s2) + (b10 * s3 + b11 * s4 + b12 * s5)
        U2 = (a02 * s0 + a12 * s1 + a22 * s2) + (b20 * s3 + b21 * s4 + b22 * s5)
        U3 = (b00 * s0 + b10 * s1 + b20 * s2) + (c00 * s3 + c01 * s4 + c02 * s5)
        U4 = (b01 * s0 + b11 * s1 + b21 * s2) + (c01 * s3 + c11 * s4 + c12 * s5)
        U5 = (b02 * s0 + b12 * s1 + b22 * s2) + (c02 * s3 + c12 * s4 + c22 * s5)
        D = ((s0 * U0 + s1 * U1 + s2 * U2) + (s3 * U3 + s4 * U4 + s5 * U5)) + C[i, _ARM]
        u = tau[i - 1] - ((s0 * f0 + s1 * f1 + s2 * f2) + (s3 * t0 + s4 * t1 + s5 * t2))
        dinv = 1.0 / D
        W[i, _U], W[i, _U + 1], W[i, _U + 2], W[i, _U + 3], W[i, _U + 4], W[i, _U + 5] = U0, U1, U2, U3, U4, U5
        W[i, _DINV], W[i, _UU] = dinv, u
        lam = int(C[i, _PAR])
        if lam > 0:
            V0, V1, V2, V3, V4, V5 = U0 * dinv, U1 * dinv, U2 * dinv, U3 * dinv, U4 * dinv, U5 * dinv
            a00, a01, a02, a11, a12, a22 = a00 - V0 * U0, a01 - V0 * U1, a02 - V0 * U2, a11 - V1 * U1, \
                a12 - V1 * U2, a22 - V2 * U2
            b00, b01, b02 = b00 - V0 * U3, b01 - V0 * U4, b02 - V0 * U5
            b10, b11, b12 = b10 - V1 * U3, b11 - V1 * U4, b12 - V1 * U5
            b20, b21, b22 = b20 - V2 * U3, b21 - V2 * U4, b22 - V2 * U5
            c00, c01, c02, c11, c12, c22 = c00 - V3 * U3, c01 - V3 * U4, c02 - V3 * U5, c11 - V4 * U4, \
                c12 - V4 * U5, c22 - V5 * U5
            e0, e1, e2, e3, e4, e5 = W[i, _A], W[i, _A + 1], W[i, _A + 2], W[i, _A + 3], W[i, _A + 4], W[i, _A + 5]
            W[lam, _F] += f0 + ((a00 * e0 + a01 * e1 + a02 * e2) + (b00 * e3 + b01 * e4 + b02 * e5) + V0 * u)
            W[lam, _F + 1] += f1 + ((a01 * e0 + a11 * e1 + a12 * e2) + (b10 * e3 + b11 * e4 + b12 * e5) + V1 * u)
            W[lam, _F + 2] += f2 + ((a02 * e0 + a12 * e1 + a22 * e2) + (b20 * e3 + b21 * e4 + b22 * e5) + V2 * u)
            W[lam, _F + 3] += t0 + ((b00 * e0 + b10 * e1 + b20 * e2) + (c00 * e3 + c01 * e4 + c02 * e5) + V3 * u)
            W[lam, _F + 4] += t1 + ((b01 * e0 + b11 * e1 + b21 * e2) + (c01 * e3 + c11 * e4 + c12 * e5) + V4 * u)
            W[lam, _F + 5] += t2 + ((b02 * e0 + b12 * e1 + b22 * e2) + (c02 * e3 + c12 * e4 + c22 * e5) + V5 * u)
            W[lam, o] += a00
            W[lam, o + 1] += a01
            W[lam, o + 2] += a02
            W[lam, o + 3] += a11
            W[lam, o + 4] += a12
            W[lam, o + 5] += a22
            W[lam, o + 6] += b00
            W[lam, o + 7] += b01
            W[lam, o + 8] += b02
            W[lam, o + 9] += b10
            W[lam, o + 10] += b11
            W[lam, o + 11] += b12
            W[lam, o + 12] += b20
            W[lam, o + 13] += b21
            W[lam, o + 14] += b22
            W[lam, o + 15] += c00
            W[lam, o + 16] += c01
            W[lam, o + 17] += c02
            W[lam, o + 18] += c11
            W[lam, o + 19] += c12
            W[lam, o + 20] += c22
    # pass 3: a' = a_lam + c, q'' = (u - U . a') / D, a = a' + S q''
    for i in range(1, n + 1):
        lam = int(C[i, _PAR])
        e0, e1, e2 = W[lam, _A] + W[i, _A], W[lam, _A + 1] + W[i, _A + 1], W[lam, _A + 2] + W[i, _A + 2]
        e3, e4, e5 = W[lam, _A + 3] + W[i, _A + 3], W[lam, _A + 4] + W[i, _A + 4], W[lam, _A + 5] + W[i, _A + 5]
        x = W[i, _DINV] * (W[i, _UU] - ((W[i, _U] * e0 + W[i, _U + 1] * e1 + W[i, _U + 2] * e2)
                                        + (W[i, _U + 3] * e3 + W[i, _U + 4] * e4 + W[i, _U + 5] * e5)))
        qdd[i - 1] = x
        W[i, _A], W[i, _A + 1], W[i, _A + 2] = e0 + W[i, _S] * x, e1 + W[i, _S + 1] * x, e2 + W[i, _S + 2] * x
        W[i, _A + 3], W[i, _A + 4], W[i, _A + 5] = (e3 + W[i, _S + 3] * x, e4 + W[i, _S + 4] * x,
                                                    e5 + W[i, _S + 5] * x)


# planar chains: the same algorithms on 3-vectors (v_x, v_y, w) in the plane (e1, e2) about the
# reference point. Motions m = (v; w), forces f = (f; t); with n x (a, b) = (-b, a):
#   m1 x m2 = (w2 v1_y - w1 v2_y, w1 v2_x - w2 v1_x, 0),  m x* f = (-w f_y, w f_x, v_x f_y - v_y f_x),
#   a body's inertia about the point: [[m, 0, -H_y], [0, m, H_x], [-H_y, H_x, J]] (H its first moment)


@njit(inline="always", **_JIT)
def _planar_kinematics(C, q, qd, qdd, accumulate, use_qdd, W):
    # the angle Theta_i = Theta_lam + sigma_i q_i of every body, its sin and cos, the joint's origin
    # x_i = x_lam + R(Theta_lam) d_i, S_i = sigma_i (x_y, -x_x, 1), v_i, and a_i = a_lam + c_i (+ S q''
    # when use_qdd) when accumulate, else the bias acceleration c_i = v_i x S q'_i alone (ABA's)
    n = C.shape[0] - 1
    W[0, _WT], W[0, _WS], W[0, _WC] = 0.0, 0.0, 1.0
    W[0, _WX], W[0, _WX + 1] = C[0, _PX0], C[0, _PX0 + 1]
    W[0, _WV], W[0, _WV + 1], W[0, _WV + 2] = 0.0, 0.0, 0.0
    W[0, _WA], W[0, _WA + 1], W[0, _WA + 2] = -C[0, _PG], -C[0, _PG + 1], 0.0
    for i in range(1, n + 1):
        W[i, _WT] = W[int(C[i, _PAR]), _WT] + C[i, _QSIG] * q[i - 1]
    for i in range(1, n + 1):
        x = W[i, _WT]
        W[i, _WS] = math.sin(x)
        W[i, _WC] = math.cos(x)
    for i in range(1, n + 1):
        lam = int(C[i, _PAR])
        sl, cl = W[lam, _WS], W[lam, _WC]
        d0, d1 = C[i, _QD], C[i, _QD + 1]
        x0 = W[lam, _WX] + (cl * d0 - sl * d1)
        x1 = W[lam, _WX + 1] + (sl * d0 + cl * d1)
        W[i, _WX], W[i, _WX + 1] = x0, x1
        sg = C[i, _QSIG]
        s0, s1, s2 = sg * x1, -(sg * x0), sg
        W[i, _WS3], W[i, _WS3 + 1], W[i, _WS3 + 2] = s0, s1, s2
        qdi = qd[i - 1]
        u0, u1, u2 = s0 * qdi, s1 * qdi, s2 * qdi
        v0, v1, w = W[lam, _WV] + u0, W[lam, _WV + 1] + u1, W[lam, _WV + 2] + u2
        W[i, _WV], W[i, _WV + 1], W[i, _WV + 2] = v0, v1, w
        c0, c1 = u2 * v1 - w * u1, w * u0 - u2 * v0  # v x S q'
        if not accumulate:
            W[i, _WA], W[i, _WA + 1], W[i, _WA + 2] = c0, c1, 0.0
        elif use_qdd:
            x = qdd[i - 1]
            W[i, _WA] = W[lam, _WA] + (s0 * x + c0)
            W[i, _WA + 1] = W[lam, _WA + 1] + (s1 * x + c1)
            W[i, _WA + 2] = W[lam, _WA + 2] + s2 * x
        else:
            W[i, _WA], W[i, _WA + 1], W[i, _WA + 2] = W[lam, _WA] + c0, W[lam, _WA + 1] + c1, W[lam, _WA + 2]


@njit(inline="always", **_JIT)
def _planar_inertia(C, W, i):
    # body i about the reference point: m, H = m x + R(Theta) g, J = J_i + 2 x . R(Theta) g + m x . x
    m = C[i, _PI]
    s, c = W[i, _WS], W[i, _WC]
    g0, g1 = C[i, _QG], C[i, _QG + 1]
    r0, r1 = c * g0 - s * g1, s * g0 + c * g1
    x0, x1 = W[i, _WX], W[i, _WX + 1]
    return m, m * x0 + r0, m * x1 + r1, C[i, _QJ] + 2.0 * (x0 * r0 + x1 * r1) + m * (x0 * x0 + x1 * x1)


@njit(**_JIT)
def _planar_bias_force(m, hx, hy, J, v0, v1, w, a0, a1, aw):
    # I a + v x* I v
    g0, g1, g2 = m * v0 - hy * w, m * v1 + hx * w, (hx * v1 - hy * v0) + J * w
    return ((m * a0 - hy * aw) - w * g1, (m * a1 + hx * aw) + w * g0,
            ((hx * a1 - hy * a0) + J * aw) + (v0 * g1 - v1 * g0))


@njit(inline="always", **_JIT)
def _planar_aba(C, q, qd, tau, qdd, W):
    n = C.shape[0] - 1
    _planar_kinematics(C, q, qd, qd, False, False, W)
    for i in range(1, n + 1):
        m, hx, hy, J = _planar_inertia(C, W, i)
        W[i, _WI], W[i, _WI + 1], W[i, _WI + 2], W[i, _WI + 3], W[i, _WI + 4], W[i, _WI + 5] = m, 0.0, -hy, m, hx, J
        (W[i, _WF], W[i, _WF + 1],
         W[i, _WF + 2]) = _planar_bias_force(m, hx, hy, J, W[i, _WV], W[i, _WV + 1], W[i, _WV + 2], 0.0, 0.0, 0.0)
    for i in range(n, 0, -1):
        a00, a01, a02, a11, a12, a22 = (W[i, _WI], W[i, _WI + 1], W[i, _WI + 2], W[i, _WI + 3], W[i, _WI + 4],
                                        W[i, _WI + 5])
        s0, s1, s2 = W[i, _WS3], W[i, _WS3 + 1], W[i, _WS3 + 2]
        U0 = a00 * s0 + a01 * s1 + a02 * s2
        U1 = a01 * s0 + a11 * s1 + a12 * s2
        U2 = a02 * s0 + a12 * s1 + a22 * s2
        D = (s0 * U0 + s1 * U1 + s2 * U2) + C[i, _ARM]
        f0, f1, f2 = W[i, _WF], W[i, _WF + 1], W[i, _WF + 2]
        u = tau[i - 1] - (s0 * f0 + s1 * f1 + s2 * f2)
        dinv = 1.0 / D
        W[i, _WU], W[i, _WU + 1], W[i, _WU + 2], W[i, _WDI], W[i, _WUU] = U0, U1, U2, dinv, u
        lam = int(C[i, _PAR])
        if lam > 0:
            V0, V1, V2 = U0 * dinv, U1 * dinv, U2 * dinv
            a00, a01, a02, a11, a12, a22 = a00 - V0 * U0, a01 - V0 * U1, a02 - V0 * U2, a11 - V1 * U1, \
                a12 - V1 * U2, a22 - V2 * U2
            e0, e1, e2 = W[i, _WA], W[i, _WA + 1], W[i, _WA + 2]
            W[lam, _WF] += f0 + ((a00 * e0 + a01 * e1 + a02 * e2) + V0 * u)
            W[lam, _WF + 1] += f1 + ((a01 * e0 + a11 * e1 + a12 * e2) + V1 * u)
            W[lam, _WF + 2] += f2 + ((a02 * e0 + a12 * e1 + a22 * e2) + V2 * u)
            W[lam, _WI] += a00
            W[lam, _WI + 1] += a01
            W[lam, _WI + 2] += a02
            W[lam, _WI + 3] += a11
            W[lam, _WI + 4] += a12
            W[lam, _WI + 5] += a22
    for i in range(1, n + 1):
        lam = int(C[i, _PAR])
        e0 = W[lam, _WA] + W[i, _WA]
        e1 = W[lam, _WA + 1] + W[i, _WA + 1]
        e2 = W[lam, _WA + 2] + W[i, _WA + 2]
        x = W[i, _WDI] * (W[i, _WUU] - (W[i, _WU] * e0 + W[i, _WU + 1] * e1 + W[i, _WU + 2] * e2))
        qdd[i - 1] = x
        W[i, _WA], W[i, _WA + 1], W[i, _WA + 2] = e0 + W[i, _WS3] * x, e1 + W[i, _WS3 + 1] * x, e2 + W[i, _WS3 + 2] * x


@njit(inline="always", **_JIT)
def _planar_rnea(C, q, qd, qdd, tau, W):
    n = C.shape[0] - 1
    _planar_kinematics(C, q, qd, qdd, True, True, W)
    for i in range(1, n + 1):
        m, hx, hy, J = _planar_inertia(C, W, i)
        (W[i, _WF], W[i, _WF + 1],
         W[i, _WF + 2]) = _planar_bias_force(m, hx, hy, J, W[i, _WV], W[i, _WV + 1], W[i, _WV + 2], W[i, _WA],
                                             W[i, _WA + 1], W[i, _WA + 2])
    for i in range(n, 0, -1):
        f0, f1, f2 = W[i, _WF], W[i, _WF + 1], W[i, _WF + 2]
        tau[i - 1] = (W[i, _WS3] * f0 + W[i, _WS3 + 1] * f1 + W[i, _WS3 + 2] * f2) + C[i, _ARM] * qdd[i - 1]
        lam = int(C[i, _PAR])
        if lam > 0:
            W[lam, _WF] += f0
            W[lam, _WF + 1] += f1
            W[lam, _WF + 2] += f2


@njit(inline="always", **_JIT)
def _planar_coefficients(C, W, i, j):
    # s . Yb_i (10,) in Pinocchio's columns of body i, s = S_j: the plane's coefficients of m, H, J
    # mapped back onto the body frame's parameters (H = m x + R(Theta) P_i h, J = nn . I + ...)
    sx, sy, sw = W[j, _WS3], W[j, _WS3 + 1], W[j, _WS3 + 2]
    v0, v1, w = W[i, _WV], W[i, _WV + 1], W[i, _WV + 2]
    a0, a1, aw = W[i, _WA], W[i, _WA + 1], W[i, _WA + 2]
    al = a0 - w * v1  # the acceleration of the body's point at the reference point
    be = a1 + w * v0
    cm = sx * al + sy * be
    ww = w * w
    chx = (sy * aw - sx * ww) + sw * be
    chy = -(sx * aw + sy * ww) - sw * al
    cj = sw * aw
    x0, x1 = W[i, _WX], W[i, _WX + 1]
    k0, k1 = chx + 2.0 * cj * x0, chy + 2.0 * cj * x1
    s, c = W[i, _WS], W[i, _WC]
    r0, r1 = c * k0 + s * k1, c * k1 - s * k0  # R(Theta)^T k
    return (cm + (chx * x0 + chy * x1) + cj * (x0 * x0 + x1 * x1), C[i, _QP] * r0 + C[i, _QP + 3] * r1,
            C[i, _QP + 1] * r0 + C[i, _QP + 4] * r1, C[i, _QP + 2] * r0 + C[i, _QP + 5] * r1, cj * C[i, _QNN],
            cj * C[i, _QNN + 1], cj * C[i, _QNN + 2], cj * C[i, _QNN + 3], cj * C[i, _QNN + 4], cj * C[i, _QNN + 5])


# the public kernels


@njit(**_JIT)
def joint_torque_regressor(chain, q, qd, qdd, Y, work):
    """Pinocchio's ``computeJointTorqueRegressor`` (n, 10 n) into ``Y``: the joint
    torques tau = Y pi (armature q'' aside), pi the bodies' ``toDynamicParameters()``
    stacked. ``chain`` is ChainArrays.packed; q, qd, qdd (n,); ``work`` :func:`chain_work`."""
    n = chain.shape[0] - 1
    planar = chain[0, _PLANAR] != 0.0
    if planar:
        _planar_kinematics(chain, q, qd, qdd, True, True, work)
    else:
        _forward(chain, q, qd, qdd, True, True, work)
    for r in range(n):
        for c in range(10 * n):
            Y[r, c] = 0.0
    for i in range(1, n + 1):
        b = 10 * (i - 1)
        j = i
        while j > 0:
            if planar:
                c0, c1, c2, c3, c4, c5, c6, c7, c8, c9 = _planar_coefficients(chain, work, i, j)
            else:
                c0, c1, c2, c3, c4, c5, c6, c7, c8, c9 = _body_coefficients(work, i, _AN + 6 * j)
            r = j - 1
            Y[r, b], Y[r, b + 1], Y[r, b + 2], Y[r, b + 3], Y[r, b + 4] = c0, c1, c2, c3, c4
            Y[r, b + 5], Y[r, b + 6], Y[r, b + 7], Y[r, b + 8], Y[r, b + 9] = c5, c6, c7, c8, c9
            j = int(chain[j, _PAR])


@njit(**_JIT)
def regressor_columns(chain, q, qd, cols, inv, Psi, work):
    """The law's regressor (n, p) into ``Psi``: Psi[:, k] = Y(q, q', 0)[:, cols[k]] * inv[k]
    (C(q, q') q' + G(q) = Y pi), the selected columns only, no full Y formed. ``cols``
    (p,) int64, distinct, in [0, 10 n); ``inv`` (p,) the inverses of the columns' scales."""
    n = chain.shape[0] - 1
    p = cols.shape[0]
    for i in range(1, n + 1):
        for r in range(10):
            work[i, _MAP + r] = 0.0
    for k in range(p):
        c = cols[k]
        work[c // 10 + 1, _MAP + c % 10] = k + 1.0
    for r in range(n):
        for k in range(p):
            Psi[r, k] = 0.0
    if chain[0, _PLANAR] != 0.0:
        _planar_kinematics(chain, q, qd, qd, True, False, work)
        for i in range(1, n + 1):
            j = i
            while j > 0:
                cs = _planar_coefficients(chain, work, i, j)
                r = j - 1
                for t in range(10):
                    k = int(work[i, _MAP + t]) - 1
                    if k >= 0:
                        Psi[r, k] = cs[t] * inv[k]
                j = int(chain[j, _PAR])
        return
    # the forward pass of _forward (q'' = 0) with each pair's entries computed as its
    # ancestor's subspace reaches the body, in registers
    _set_root(chain, work)
    _sincos(chain, q, work)
    for i in range(1, n + 1):
        lam = int(chain[i, _PAR])
        r00, r01, r02, r10, r11, r12, r20, r21, r22, p0, p1, p2 = _placement(chain, i, q[i - 1], work[i, _SC],
                                                                              work[i, _SC + 1])
        v0, v1, v2, w0, w1, w2 = _motion_in(r00, r01, r02, r10, r11, r12, r20, r21, r22, p0, p1, p2, work[lam, _V],
                                            work[lam, _V + 1], work[lam, _V + 2], work[lam, _V + 3],
                                            work[lam, _V + 4], work[lam, _V + 5])
        b0, b1, b2, e0, e1, e2 = _motion_in(r00, r01, r02, r10, r11, r12, r20, r21, r22, p0, p1, p2, work[lam, _A],
                                            work[lam, _A + 1], work[lam, _A + 2], work[lam, _A + 3],
                                            work[lam, _A + 4], work[lam, _A + 5])
        s0, s1, s2, s3, s4, s5 = _subspace(chain, i)
        qdi = qd[i - 1]
        u0, u1, u2, u3, u4, u5 = s0 * qdi, s1 * qdi, s2 * qdi, s3 * qdi, s4 * qdi, s5 * qdi
        v0, v1, v2, w0, w1, w2 = v0 + u0, v1 + u1, v2 + u2, w0 + u3, w1 + u4, w2 + u5
        c0, c1, c2 = _cross(w0, w1, w2, u0, u1, u2)
        d0, d1, d2 = _cross(v0, v1, v2, u3, u4, u5)
        k0, k1, k2 = _cross(w0, w1, w2, u3, u4, u5)
        b0, b1, b2, e0, e1, e2 = b0 + (c0 + d0), b1 + (c1 + d1), b2 + (c2 + d2), e0 + k0, e1 + k1, e2 + k2
        work[i, _V], work[i, _V + 1], work[i, _V + 2] = v0, v1, v2
        work[i, _V + 3], work[i, _V + 4], work[i, _V + 5] = w0, w1, w2
        work[i, _A], work[i, _A + 1], work[i, _A + 2], work[i, _A + 3], work[i, _A + 4], work[i, _A + 5] = (
            b0, b1, b2, e0, e1, e2)
        c0, c1, c2 = _cross(w0, w1, w2, v0, v1, v2)
        ap0, ap1, ap2 = b0 + c0, b1 + c1, b2 + c2
        j = i
        while j > 0:
            o = _AN + 6 * j
            if j != i:  # S_j in frame i, from the parent's frame
                s0, s1, s2, s3, s4, s5 = _motion_in(r00, r01, r02, r10, r11, r12, r20, r21, r22, p0, p1, p2,
                                                    work[lam, o], work[lam, o + 1], work[lam, o + 2],
                                                    work[lam, o + 3], work[lam, o + 4], work[lam, o + 5])
            work[i, o], work[i, o + 1], work[i, o + 2], work[i, o + 3], work[i, o + 4], work[i, o + 5] = (
                s0, s1, s2, s3, s4, s5)
            cs = _coefficients(s0, s1, s2, s3, s4, s5, w0, w1, w2, ap0, ap1, ap2, e0, e1, e2)
            r = j - 1
            for t in range(10):
                k = int(work[i, _MAP + t]) - 1
                if k >= 0:
                    Psi[r, k] = cs[t] * inv[k]
            j = int(chain[j, _PAR])


@njit(**_JIT)
def aba(chain, q, qd, tau, qdd, work):
    """Pinocchio's ``aba`` (n,) into ``qdd``: the accelerations under the joint torques
    ``tau``, (M(q) + diag(armature)) q'' = tau - C(q, q') q' - G(q), by the
    articulated-body algorithm."""
    if chain[0, _PLANAR] != 0.0:
        _planar_aba(chain, q, qd, tau, qdd, work)
    else:
        _aba(chain, q, qd, tau, qdd, work)


@njit(**_JIT)
def chain_rk4(chain, dt, s, q, qd, tau, tab, qn, qdn, work):
    """``UrdfPlant.step`` compiled: (q, q') at t_{s+1} into ``qn``, ``qdn`` (n,) from
    (q, q') at t_s, the torque ``tau`` (n,) held over the step ``dt`` [s], the net
    external torque ``tab[h, 1]`` (``tab`` (2S+1, 2, n)) added at t_s (h = 2 s),
    t_s + dt/2 (2 s + 1, the two middle stages) and t_{s+1} (2 s + 2), the stages'
    accelerations from :func:`aba`. The arithmetic of ``kernels.rk4_stage`` and
    ``kernels.rk4_combine``, in their order: the same bits as ``UrdfPlant.step``
    with this ABA in place of Pinocchio's."""
    n = chain.shape[0] - 1
    o = n + 1
    qs, vs, us = work[o], work[o + 1], work[o + 2]
    h = 0.5 * dt
    # one loop over the stages, so that the ABA's code is there once (four inlined copies overflow
    # the instruction cache between two calls from Python)
    for stage in range(4):
        net = tab[2 * s + (stage + 1) // 2, 1]  # t_s, t_s + dt/2, t_s + dt/2, t_s + dt
        if stage == 0:  # rk4_stage(-1, ...)
            for j in range(n):
                qs[j], vs[j] = q[j], qd[j]
                us[j] = tau[j] + net[j]
        else:  # rk4_stage(stage - 1, ...), from the previous stage's acceleration
            hh = dt if stage == 3 else h
            acc = work[o + 2 + stage]
            for j in range(n):
                qs[j], vs[j] = q[j] + hh * vs[j], qd[j] + hh * acc[j]
                us[j] = tau[j] + net[j]
        if chain[0, _DAMPED] != 0.0:  # the joints' viscous friction at the stage's speeds
            for j in range(n):
                us[j] -= chain[j + 1, _DAMP] * vs[j]
        if chain[0, _PLANAR] != 0.0:
            _planar_aba(chain, qs, vs, us, work[o + 3 + stage], work)
        else:
            _aba(chain, qs, vs, us, work[o + 3 + stage], work)
    a1, a2, a3, a4 = work[o + 3], work[o + 4], work[o + 5], work[o + 6]
    k = dt / 6.0
    for j in range(n):  # rk4_combine
        v = qd[j]
        qn[j] = q[j] + k * (v + 2.0 * (v + h * a1[j]) + 2.0 * (v + h * a2[j]) + (v + dt * a3[j]))
        qdn[j] = v + k * (a1[j] + 2.0 * a2[j] + 2.0 * a3[j] + a4[j])
