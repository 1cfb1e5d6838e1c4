"""The feedback each real-arm team's disturbance needs (docs/learning.md, "What a sampled
feedback can hold").

    .venv/bin/python docs/learning/arms/feedback_needed.py [TEAM.toml ...]

Per team (default: every file of docs/learning/arms): for every agent at its start pose,
the acceleration the disturbance gives each joint with every term at its peak,
a_d = |M(q)^-1| |d|, over the joint's speed limit: the rate [1/s] a first-order feedback
needs to keep that joint below its limit before the disturbance is learned. Prints the
largest, its agent and joint.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from dilic.agents import config
from dilic.agents.core import arms
from dilic.agents.services.coordinator import agent_slice


def needed(path: Path) -> tuple[float, str]:
    exp = config.load(path)
    worst, what = 0.0, ""
    for a in exp.agents:
        c = agent_slice(exp, a.id)
        Minv = np.linalg.inv(np.array(arms.inertia_matrix(c.arm, c.initial_q)))
        d = np.array([sum(abs(t.amplitude) for t in j.terms) for j in (a.disturbance or exp.disturbance).joints])
        acc = np.abs(Minv) @ d
        rate = acc / np.array(c.arm.qd_max)
        j = int(np.argmax(rate))
        if rate[j] > worst:
            worst = float(rate[j])
            what = f"agent {a.id} joint {j + 1}: a_d {acc[j]:.4g} rad/s^2, qd_max {c.arm.qd_max[j]:.3g} rad/s"
    return worst, what


def main() -> None:
    paths = [Path(p) for p in sys.argv[1:]] or sorted(Path(__file__).parent.glob("*.toml"))
    for p in paths:
        rate, what = needed(p)
        print(f"{p.stem:32s} {rate:8.0f} /s  {what}")


if __name__ == "__main__":
    main()
