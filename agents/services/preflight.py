"""The first trial, dry-run on the arms' models before anything moves.

``dilic config check`` runs trial 1 of an experiment at its full length, in this
process, on each arm's model (or its MuJoCo plant), and writes nothing. A first
trial that would end on a safety stop or a divergence is then known before a run
starts, with the reason in the arm's own terms: which joint, its inertia at the
start pose, and how fast the disturbance and the gravity the law has not yet
learned accelerate it, against how fast the law's feedback answers.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass

import numpy as np

from ..config.experiment import Experiment
from ..core import arms, ends
from ..core.trial_length import Fixed
from .coordinator import agent_slice
from .simulate import simulate


@dataclass(frozen=True)
class FirstTrial:
    samples: int  # samples trial 1 ran
    of: int  # samples of the nominal trial
    status: str  # its metrics.csv status: complete, or why it ended
    why: str  # what drove it past a limit, in the arm's terms ("" if it did not fail)

    @property
    def failed(self) -> bool:
        """Ended on a safety stop or a divergence (the law and the plant alone)."""
        return ends.kind_of(self.status) in ends.FAILURES


def dry_runnable(exp: Experiment) -> bool:
    """Every plant can run here: an adapter's or a ROS 2 plant is another program's (a robot)."""
    return all(exp.arm_of(a.id).plant not in ("adapter", "ros2") for a in exp.agents)


def first_trial(exp: Experiment) -> FirstTrial:
    """Trial 1 of ``exp`` at its full length T, in memory (:func:`dry_runnable` first)."""
    one = exp.model_copy(update={"iterations": 1, "trial_length": Fixed()})
    row = simulate(experiment=one)[0]
    first = FirstTrial(samples=row["samples"], of=exp.samples, status=row["status"], why="")
    return dataclasses.replace(first, why=explain(exp, first.status)) if first.failed else first


_JOINT = re.compile(r"agent (\d+), \|q(\d+)(')?\|")


def explain(exp: Experiment, status: str) -> str:
    """What accelerates the joint a safety stop names, at its start pose: the
    disturbance d and (unlearned in trial 1) gravity, through M(q)^-1, against the
    joint's speed limit and the time the law's feedback takes (1 / P)."""
    m = _JOINT.search(status)
    if not m:
        return ""
    i, j = int(m.group(1)), int(m.group(2)) - 1
    cfg = agent_slice(exp, i)
    arm = cfg.arm
    q = list(cfg.initial_q)
    # a URDF arm's model built once, for its M, G and joint names
    model = arms.urdf_model(arm) if arm.model == "urdf" else None
    M = np.array(model.inertia_matrix(q) if model is not None else arms.inertia_matrix(arm, q))
    Minv = np.linalg.inv(M)
    times = np.linspace(0.0, exp.T, 2001)
    d = cfg.disturbance.array(times)  # (t, n) [N m]
    a_d = float(np.max(np.abs(d @ Minv.T)[:, j]))
    d_j = float(np.max(np.abs(d[:, j])))
    G = model.gravity(q) if model is not None else arms.gravity(arm, q)
    a_g = 0.0 if cfg.theta0 is not None else float(abs((Minv @ np.array(G))[j]))
    P = exp.gains.P_at(1, len(q), exp.dt)[j]
    limit = arm.qd_max[j]
    name = (model.joints if model is not None else arms.TWO_LINK_JOINTS)[j]
    a = a_d + a_g
    head = (f"agent {i}'s joint {j + 1} ({name}): its inertia at the start pose is {M[j, j]:.3g} kg m^2; "
            f"the disturbance d (up to {d_j:.3g} N m on it) accelerates it at up to {a_d:.3g} rad/s^2"
            + (f", and gravity, which the law has not learned in trial 1, at {a_g:.3g} rad/s^2" if a_g else ""))
    reach = limit / a if a > 0 else math.inf
    if reach < 1.0 / P:
        return (f"{head}: at that rate it reaches its speed limit of {limit:.3g} rad/s in {1e3 * reach:.3g} ms, "
                f"before the law's feedback answers (P = {P:.3g} /s: about {1e3 / P:.3g} ms). A URDF holds no motor "
                f"inertia: give the joint's reflected rotor inertia (arm.armature), a smaller disturbance there, "
                f"or a higher speed limit (arm.qd_max) if the arm has one")
    return (f"{head}, which alone would take {reach:.3g} s to reach its speed limit of {limit:.3g} rad/s: the law's "
            f"own feedback moves it past the limit at dt = {exp.dt:g} s; try a shorter dt")
