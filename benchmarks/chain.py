"""Microseconds per call of a URDF arm's per-sample dynamics: today's path (Pinocchio
called from Python) against the compiled kernels of ``dilic.agents.core.chain``.

    .venv/bin/python benchmarks/chain.py [--number N] [--repeat R]

For the Franka Panda (fingers locked), the xArm7, the UR5 and the 3-link example arm,
in one run, each figure the best of R rounds of N calls (the rounds of all the
figures interleaved, after a warm-up call that compiles or loads the kernels):

  regressor   pinocchio.computeJointTorqueRegressor + kernels.take_columns (UrdfModel.regressor
              before the compiled chain) against chain.regressor_columns
  aba         pinocchio.aba against chain.aba
  step        RK4 with four pinocchio.aba and kernels.rk4_stage / rk4_combine (UrdfPlant.step
              before the compiled chain) against chain.chain_rk4
  agent step  regressor + step, the arm's part of one agent-step
  floor       an empty compiled function with the arguments of regressor_columns +
              chain_rk4: what numba's dispatch from Python costs alone

Each compiled result is checked against Pinocchio's before it is timed.
"""

from __future__ import annotations

import argparse
import platform
import sys
import sysconfig
import timeit
from pathlib import Path

import numpy as np
from numba import njit

ROOT = Path(__file__).resolve().parent.parent
ROBOTS = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
ARMS = [  # name, URDF, joints (None: all)
    ("panda", ROBOTS / "panda_description/urdf/panda.urdf", tuple(f"panda_joint{i}" for i in range(1, 8))),
    ("xarm7", ROBOTS / "xarm_description/urdf/xarm7.urdf", None),
    ("ur5", ROBOTS / "ur_description/urdf/ur5_robot.urdf", None),
    ("three_link", ROOT / "examples/arms/three_link.urdf", None),
]


@njit(cache=False)
def _floor_regressor(chain, q, qd, cols, inv, Psi, work):
    pass


@njit(cache=False)
def _floor_step(chain, dt, s, q, qd, tau, tab, qn, qdn, work):
    pass


class PinocchioPath:
    """The per-sample calls of a URDF arm before the compiled chain: UrdfModel.regressor
    and UrdfPlant.step as they were, Pinocchio called from Python."""

    def __init__(self, pin, m, cols, inv, dt, tab) -> None:
        from dilic.agents.core import kernels

        self.kernels, self.pin, self.m, self.cols, self.inv, self.dt, self.tab = kernels, pin, m, cols, inv, dt, tab
        self.d, self.d2 = m.createData(), m.createData()
        n = m.nv
        self._zero, self._qs, self._vs, self._us = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)
        self._aba = pin.aba

    def regressor(self, q, qd, Psi) -> None:
        self.kernels.take_columns(self.pin.computeJointTorqueRegressor(self.m, self.d, q, qd, self._zero),
                                  self.cols, self.inv, Psi)

    def step(self, s, q, qd, tau, qn, qdn) -> None:
        dt, aba, m, d, tab = self.dt, self._aba, self.m, self.d2, self.tab
        qs, vs, us, stage = self._qs, self._vs, self._us, self.kernels.rk4_stage
        stage(-1, dt, q, qd, qd, tau, tab[2 * s, 1], qs, vs, us)
        a1 = aba(m, d, qs, vs, us)
        stage(0, dt, q, qd, a1, tau, tab[2 * s + 1, 1], qs, vs, us)
        a2 = aba(m, d, qs, vs, us)
        stage(1, dt, q, qd, a2, tau, tab[2 * s + 1, 1], qs, vs, us)
        a3 = aba(m, d, qs, vs, us)
        stage(2, dt, q, qd, a3, tau, tab[2 * s + 2, 1], qs, vs, us)
        a4 = aba(m, d, qs, vs, us)
        self.kernels.rk4_combine(dt, q, qd, a1, a2, a3, a4, qn, qdn)


def measure(fns: dict, number: int, repeat: int) -> dict:
    """us per call of each of ``fns``, the best of ``repeat`` interleaved rounds of ``number`` calls."""
    for f in fns.values():
        f()
    best = dict.fromkeys(fns, float("inf"))
    for _ in range(repeat):
        for name, f in fns.items():
            best[name] = min(best[name], timeit.timeit(f, number=number) / number * 1e6)
    return best


def arm_figures(name: str, urdf: Path, joints, number: int, repeat: int) -> dict:
    import pinocchio as pin

    from dilic.agents.core import arms, chain

    model = arms.UrdfModel(urdf.read_text(), joints)
    n, dt, S = model.n, 1e-3, 8
    rng = np.random.default_rng(0)
    tab = np.ascontiguousarray(rng.normal(0.0, 0.1, (2 * S + 1, 2, n)))
    m, d = model.model, model.model.createData()
    ca = chain.chain_arrays(m)
    C, W = ca.packed.copy(), chain.chain_work(ca)
    C[0, chain._DAMPED] = 0.0  # today's path (Pinocchio's ABA) leaves the URDF's damping out; so does this check
    lo, hi, _ = model.limits()
    q, qd = rng.uniform(lo, hi), rng.uniform(-1.0, 1.0, n)
    tau = pin.rnea(m, d, q, qd, np.zeros(n)) + rng.normal(0.0, 1.0, n)
    cols, inv = model.columns, model._inv
    old = PinocchioPath(pin, m, cols, inv, dt, tab)
    s = 3
    Psi, Psi0 = np.zeros((n, model.p)), np.zeros((n, model.p))
    qdd = np.zeros(n)
    qn, qdn, qn0, qdn0 = np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n)

    # the compiled results are Pinocchio's (to rounding) before they are timed
    old.regressor(q, qd, Psi0)
    chain.regressor_columns(C, q, qd, cols, inv, Psi, W)
    np.testing.assert_allclose(Psi, Psi0, rtol=0, atol=1e-12 * np.linalg.norm(Psi0))
    chain.aba(C, q, qd, tau, qdd, W)
    ref = pin.aba(m, d, q, qd, tau)
    np.testing.assert_allclose(qdd, ref, rtol=0, atol=1e-12 * np.linalg.norm(ref))
    old.step(s, q, qd, tau, qn0, qdn0)
    chain.chain_rk4(C, dt, s, q, qd, tau, tab, qn, qdn, W)
    np.testing.assert_allclose(qdn, qdn0, rtol=0, atol=1e-12 * np.linalg.norm(qdn0))

    reg, rk4, caba = chain.regressor_columns, chain.chain_rk4, chain.aba
    fr, fs = _floor_regressor, _floor_step
    fns = {
        "regressor_py": lambda: old.regressor(q, qd, Psi0),
        "regressor_c": lambda: reg(C, q, qd, cols, inv, Psi, W),
        "aba_py": lambda: pin.aba(m, d, q, qd, tau),
        "aba_c": lambda: caba(C, q, qd, tau, qdd, W),
        "step_py": lambda: old.step(s, q, qd, tau, qn0, qdn0),
        "step_c": lambda: rk4(C, dt, s, q, qd, tau, tab, qn, qdn, W),
        "agent_py": lambda: (old.regressor(q, qd, Psi0), old.step(s, q, qd, tau, qn0, qdn0)),
        "agent_c": lambda: (reg(C, q, qd, cols, inv, Psi, W), rk4(C, dt, s, q, qd, tau, tab, qn, qdn, W)),
        "floor": lambda: (fr(C, q, qd, cols, inv, Psi, W), fs(C, dt, s, q, qd, tau, tab, qn, qdn, W)),
    }
    out = measure(fns, number, repeat)
    out.update(n=n, p=model.p, planar=chain.is_planar(C))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--number", type=int, default=2000, help="calls per round")
    ap.add_argument("--repeat", type=int, default=15, help="rounds (the best is kept)")
    args = ap.parse_args()
    import numba
    import pinocchio

    print(f"# {platform.processor() or platform.machine()}, Python {sys.version.split()[0]}, numpy {np.__version__}, "
          f"numba {numba.__version__}, pinocchio {pinocchio.__version__}; best of {args.repeat} x {args.number} calls")
    head = (f"{'arm':<13} {'n':>2} {'p':>3}  {'regressor':>15}  {'aba':>15}  {'step (RK4)':>15}  "
            f"{'agent step':>15}  {'floor':>5}")
    print(head)
    print(f"{'':<20}  {'pin -> chain':>15}  {'pin -> chain':>15}  {'pin -> chain':>15}  {'pin -> chain':>15}")
    for name, urdf, joints in ARMS:
        f = arm_figures(name, urdf, joints, args.number, args.repeat)
        cell = lambda a, b: f"{f[a]:6.2f} -> {f[b]:5.2f}"  # noqa: E731
        label = name + (" *" if f["planar"] else "")
        print(f"{label:<13} {f['n']:>2} {f['p']:>3}  {cell('regressor_py', 'regressor_c')}  {cell('aba_py', 'aba_c')}  "
              f"{cell('step_py', 'step_c')}  {cell('agent_py', 'agent_c')}  {f['floor']:5.2f}")
    print("us per call; * a planar chain (the planar kernels); floor: numba's dispatch of the two compiled calls "
          "of an agent step, with nothing to do")


if __name__ == "__main__":
    main()
