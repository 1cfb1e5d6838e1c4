"""Impedance error and per-trial metrics (ALGORITHM.md sections 4 and 8).

gamma_i needs q_0 and eps_i0, which a follower never knows, so these run where
the whole experiment is known: in the coordinator, or on a results folder.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dilic.protocol.messages import AgentReport, Ending, Timing

from .signals import Signal

COLUMNS = (
    "iteration", "agent", "samples", "trial_length",
    "gamma_l2", "gamma_rms", "gamma_mean", "gamma_max", "tau_l2", "status",
)
# after them, in a paced run only: how each agent kept its periods (nan: an agent lost in that trial)
TIMING_COLUMNS = (
    "periods", "missed_periods", "lateness_p50_us", "lateness_p99_us", "lateness_max_us", "clock_offset_us",
)


def columns(rows: Sequence[dict]) -> tuple[str, ...]:
    """The columns of metrics.csv for ``rows``: the fixed ones, then the timing ones if a row has them."""
    return COLUMNS + TIMING_COLUMNS if any("periods" in r for r in rows) else COLUMNS


def timing_columns(t: Timing | None) -> dict[str, float | int]:
    if t is None:
        return dict.fromkeys(TIMING_COLUMNS, float("nan"))
    return {"periods": t.periods, "missed_periods": t.missed, "lateness_p50_us": t.late_p50 * 1e6,
            "lateness_p99_us": t.late_p99 * 1e6, "lateness_max_us": t.late_max * 1e6,
            "clock_offset_us": float("nan") if t.clock_offset is None else t.clock_offset * 1e6}


def sample_times(samples: int, dt: float) -> np.ndarray:
    """t_s = s dt for s = 0..samples-1 (a product, not an accumulated sum)."""
    return np.arange(samples) * dt


def reference_table(reference: Signal, samples: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """q_0(t_s) and q_0'(t_s), each (samples, n)."""
    ts = np.array([s * dt for s in range(samples)])
    return reference.array(ts, 0), reference.array(ts, 1)


def impedance_error(
    q: np.ndarray, qd: np.ndarray, tau_l: np.ndarray, q0: np.ndarray, q0d: np.ndarray,
    eps: Sequence[float], lam: Sequence[float],
) -> np.ndarray:
    """gamma = e' + Lambda e + tau_l with e = q - q_0 - eps_i0 (eq. 12); all (S_k, n)."""
    S_k = len(q)
    e = q - q0[:S_k] - np.asarray(eps)
    return (qd - q0d[:S_k]) + np.asarray(lam) * e + tau_l


def trial_metrics(gamma: np.ndarray, tau: np.ndarray, dt: float) -> dict[str, float]:
    """Section 8 metrics of one agent's trial from gamma(t_s) and tau(t_s), both (S_k, n)."""
    if len(gamma) == 0:
        nan = float("nan")
        return dict(gamma_l2=nan, gamma_rms=nan, gamma_mean=nan, gamma_max=nan, tau_l2=nan)
    g2 = np.sum(gamma * gamma, axis=1)
    gn = np.sqrt(g2)
    return dict(
        gamma_l2=float(np.sqrt(dt * g2.sum())),
        gamma_rms=float(np.sqrt(g2.mean())),
        gamma_mean=float(gn.mean()),
        gamma_max=float(gn.max()),
        tau_l2=float(np.sqrt(dt * np.sum(tau * tau))),
    )


@dataclass
class AgentResult:
    """One agent's trial as the coordinator records it."""

    report: AgentReport
    gamma: np.ndarray  # (S_k, n) impedance error at t_s
    metrics: dict[str, float]  # section 8


def agent_result(report: AgentReport, q0: np.ndarray, q0d: np.ndarray, eps: Sequence[float], lam: Sequence[float],
                 dt: float) -> AgentResult:
    """An agent's trial from its report: gamma (it needs q_0 and eps_i0) and its metrics."""
    gamma = impedance_error(report.q, report.qd, report.tau_l, q0, q0d, eps, lam)
    return AgentResult(report=report, gamma=gamma, metrics=trial_metrics(gamma, report.tau, dt))


@dataclass
class TrialResult:
    iteration: int
    samples: int  # S_k drawn
    trial_length: float  # T_k drawn [s]
    agents: dict[int, AgentResult]
    executed: int  # S_k of the team: the last sample every agent completed, plus one
    status: Ending  # complete, or why the trial ended early (dilic.agents.core.ends)

    def rows(self, dt: float) -> list[dict]:
        """The metrics.csv rows of this trial, one per agent (columns: :func:`columns`)."""
        paced = any(a.report.timing is not None for a in self.agents.values())
        return [
            {"iteration": self.iteration, "agent": i, "samples": self.executed,
             "trial_length": self.executed * dt, **a.metrics, "status": self.status.text,
             **(timing_columns(a.report.timing) if paced else {})}
            for i, a in sorted(self.agents.items())
        ]
