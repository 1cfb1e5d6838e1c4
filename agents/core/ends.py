"""Why a trial ended: the status of every metrics.csv row is ``complete`` or
``<kind>: <detail>``, the kind one of :data:`KINDS`, the detail naming the agent
where the end started (``safety stop: agent 2, |q2'| = 10.42 rad/s above 10 at
sample 2826``). The whole team's rows of a trial carry the same status.

In memory and on the wire an end is typed (``protocol.messages.Ending``: kind,
agent, sample, detail); the text is only what metrics.csv holds, and
:func:`kind_of` reads it back from there."""

from __future__ import annotations

from dilic.protocol.messages import Ending

COMPLETE = "complete"
STOPPED = "stopped"  # a stop was requested (dilic stop), or the experiment or coordinator ended
LOST = "lost"  # an agent's process ended or became unreachable
TIMEOUT = "timeout"  # an agent waited too long for a neighbour's state
DEADLINE = "deadline"  # paced: a neighbour's state came later than the hold allows
SAFETY = "safety stop"  # a state beyond the joint limits
DIVERGED = "diverged"  # a non-finite state or torque
ERROR = "error"  # the agent's own code failed
KINDS = (COMPLETE, STOPPED, LOST, TIMEOUT, DEADLINE, SAFETY, DIVERGED, ERROR)
# Ends decided by the law and the plant alone: a run with many of them is not learning.
FAILURES = (SAFETY, DIVERGED)


COMPLETED = Ending(kind=COMPLETE)


def status(kind: str, detail: str, *, agent: int | None = None, sample: int | None = None) -> Ending:
    return Ending(kind=kind, detail=detail, agent=agent, sample=sample)


def kind_of(text: str) -> str:
    """The kind of a status text of metrics.csv (an unknown text counts as an error)."""
    kind = text.split(":", 1)[0]
    return kind if kind in KINDS else ERROR


def breach(agent: int, code: int, sample: int, arm, q, qd) -> Ending:
    """The status of a breach found by ``kernels.breach`` (code 1: not finite, 2:
    beyond a limit of ``arm``) in agent's next state (q, q') after step ``sample``."""
    if code == 1:
        return status(DIVERGED, f"agent {agent} at sample {sample}", agent=agent, sample=sample)
    for j in range(len(q)):
        if not arm.q_min[j] <= q[j] <= arm.q_max[j]:
            return status(SAFETY, f"agent {agent}, q{j + 1} = {q[j]:.4g} rad outside "
                                  f"[{arm.q_min[j]:.4g}, {arm.q_max[j]:.4g}] at sample {sample}", agent=agent, sample=sample)
    j = max(range(len(qd)), key=lambda j: abs(qd[j]) / arm.qd_max[j])
    return status(SAFETY, f"agent {agent}, |q{j + 1}'| = {abs(qd[j]):.4g} rad/s above {arm.qd_max[j]:.4g} "
                          f"at sample {sample}", agent=agent, sample=sample)
