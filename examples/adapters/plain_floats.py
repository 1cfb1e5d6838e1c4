"""A plant adapter, as a hardware arm's would be written: the paper's 2-link arm in
plain Python floats (``dilic.agents.core.plant.Simulator``), outside the package.

    [arm]
    plant = "adapter"
    adapter = "plain_floats:connect"   # this file's folder on PYTHONPATH

It gives the same bits as the built-in plant (the compiled kernels evaluate the same
expressions in the same order). A hardware adapter keeps the shape of ``connect``
and ``step`` and replaces their bodies (docs/plants.md).
"""

from __future__ import annotations

from dilic.agents.core.plant import Simulator, TwoLink


class PlainFloatArm:
    def __init__(self, joints: tuple[str, ...], dt: float, net) -> None:
        self.n = len(joints)
        self.sim = Simulator(TwoLink(), dt, [tuple(row) for row in net.tolist()])

    def step(self, s, q, qd, tau, qn, qdn) -> None:
        q1, qd1 = self.sim.step(s, q.tolist(), qd.tolist(), tau.tolist())
        qn[:] = q1
        qdn[:] = qd1


def connect(joints: tuple[str, ...], dt: float, net) -> PlainFloatArm:
    """Called once by the agent when it takes its configuration slice."""
    if tuple(joints) != ("joint1", "joint2"):
        raise ValueError(f"this adapter drives the paper's two-link arm, not joints {joints}")
    return PlainFloatArm(joints, dt, net)
