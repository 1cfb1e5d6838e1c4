"""Known time functions: the reference q_0(t), the interaction force tau_e(t) and the
disturbance d(t), each a per-joint sum of sinusoids.

Evaluated with libm's sin and cos (:mod:`math`, or the same calls compiled by
numba for whole tables), not numpy's SIMD kernels, so that every host computes
the same bits for the same time.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field


class Sinusoid(BaseModel):
    """One term ``amplitude * fn(2 pi freq_hz t + phase)``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    amplitude: float  # in the signal's unit (rad, N m)
    freq_hz: float  # frequency [Hz]; 0.25 Hz is the paper's 0.5 pi rad/s
    phase: float = 0.0  # [rad]
    fn: str = Field(default="sin", pattern="^(sin|cos)$")  # "sin" or "cos"


class JointSignal(BaseModel):
    """One joint's signal: ``offset + sum(terms)``."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    offset: float = 0.0  # constant part
    terms: list[Sinusoid] = []  # sinusoidal parts


class Signal(BaseModel):
    """A vector signal of time, one :class:`JointSignal` per joint."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    joints: list[JointSignal]  # length n

    @property
    def n(self) -> int:
        return len(self.joints)

    def value(self, t: float, order: int = 0) -> list[float]:
        """The signal (order 0) or its order-th time derivative at t, per joint."""
        return [_joint_value(j, t, order) for j in self.joints]

    def table(self, times: Sequence[float], order: int = 0) -> list[list[float]]:
        """``value(t, order)`` for each t, as a list of per-joint lists."""
        return [self.value(t, order) for t in times]

    def array(self, times: np.ndarray, order: int = 0) -> np.ndarray:
        """``value(t, order)`` for each t, (len(times), n): the same bits as :meth:`table`, compiled."""
        out = np.empty((len(times), self.n))
        for j, joint in enumerate(self.joints):
            # per term, as _joint_value computes them: amplitude w**order, w, phase, which form
            terms = np.zeros((len(joint.terms), 4))
            for row, term in zip(terms, joint.terms):
                w = 2.0 * math.pi * term.freq_hz
                row[:] = term.amplitude * w**order, w, term.phase, (order + (1 if term.fn == "cos" else 0)) % 4
            _joint_table(np.asarray(times, dtype=np.float64), joint.offset if order == 0 else 0.0, terms, out[:, j])
        return out


@njit(cache=True, nogil=True, error_model="numpy")
def _joint_table(times, start, terms, out):
    # _joint_value for every t: the same operations in the same order
    for i in range(times.shape[0]):
        total = start
        for k in range(terms.shape[0]):
            x = terms[k, 1] * times[i] + terms[k, 2]
            form = int(terms[k, 3])
            if form == 0:
                base = math.sin(x)
            elif form == 1:
                base = math.cos(x)
            elif form == 2:
                base = -math.sin(x)
            else:
                base = -math.cos(x)
            total += terms[k, 0] * base
        out[i] = total


def _joint_value(joint: JointSignal, t: float, order: int) -> float:
    total = joint.offset if order == 0 else 0.0
    for term in joint.terms:
        w = 2.0 * math.pi * term.freq_hz
        x = w * t + term.phase
        # d/dt sin = w cos, d/dt cos = -w sin: the derivative cycles through 4 forms.
        shift = order + (1 if term.fn == "cos" else 0)
        base = (math.sin(x), math.cos(x), -math.sin(x), -math.cos(x))[shift % 4]
        total += term.amplitude * w**order * base
    return total
