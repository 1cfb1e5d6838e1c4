"""The learned profiles of one agent, and what happens to them between trials
(ALGORITHM.md sections 5, 5b and 7).

Profiles are learned per sample of the nominal trial and carried from iteration
to iteration; the per-sample law that writes them is compiled
(``dilic.agents.kernels``). The Q-filter between trials uses scipy on whole
profiles.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Profiles:
    """Learned estimates per sample of the nominal trial (S samples), section 5."""

    alpha: np.ndarray  # (S,) input-gain scale
    theta: np.ndarray  # (S, p) dynamics parameters
    sigma: np.ndarray  # (S, n) disturbance
    r: np.ndarray  # (S, n) reference drive (followers only; stays 0 for a leader)

    @classmethod
    def initial(cls, samples: int, n: int, p: int) -> Profiles:
        return cls(
            alpha=np.ones(samples),
            theta=np.zeros((samples, p)),
            sigma=np.zeros((samples, n)),
            r=np.zeros((samples, n)),
        )

    def arrays(self) -> dict[str, np.ndarray]:
        return {"alpha": self.alpha, "theta": self.theta, "sigma": self.sigma, "r": self.r}

    def copy(self) -> Profiles:
        return Profiles(**{k: v.copy() for k, v in self.arrays().items()})


def end_trial(profiles: Profiles, prev: Profiles, *, samples: int, written: int) -> None:
    """Keep this trial's learning for samples s < ``samples`` (the team's S_k) only:
    samples up to ``written`` that were computed beyond it get the previous
    iteration's profiles back, as for samples the trial never reached (section 7)."""
    for name, arr in profiles.arrays().items():
        if written > samples:
            arr[samples:written] = getattr(prev, name)[samples:written]


def load_q_filter() -> None:
    """Import scipy.signal now (it takes about a second), not at the end of the first trial."""
    from scipy import signal  # noqa: F401


def q_filter(profiles: Profiles, executed: int, f_q: float, dt: float) -> None:
    """Zero-phase 2nd-order Butterworth low-pass of the executed part of each profile,
    in place (section 5b). ``f_q = 0`` is the exact law (no filter)."""
    if f_q <= 0 or executed <= 30:
        return
    from scipy import signal as sps  # here, not at import: scipy.signal takes a second to load

    b, a = sps.butter(2, 2.0 * f_q * dt)
    for arr in profiles.arrays().values():
        arr[:executed] = sps.filtfilt(b, a, arr[:executed], axis=0)
