"""The learned profiles of one agent, and what happens to them between trials
(ALGORITHM.md sections 5, 5b and 7).

Profiles are learned per sample of the nominal trial and carried from iteration
to iteration; the per-sample law that writes them is compiled
(``dilic.agents.core.kernels``). The Q-filter between trials uses scipy on whole
profiles.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np


@dataclass
class Profiles:
    """Learned estimates per sample of the nominal trial (S samples), section 5."""

    alpha: np.ndarray  # (S,) input-gain scale
    theta: np.ndarray  # (S, p) dynamics parameters
    sigma: np.ndarray  # (S, n) disturbance
    r: np.ndarray  # (S, n) reference drive (followers only; stays 0 for a leader)
    reach: int = 0  # samples executed by the longest trial these profiles learned from
    # (S, n) [rad] the pose of the last trial that reached each sample, its start pose
    # where none did (the input scale along the path, gains.input_path); None
    # without it. Not learned: none of the steps between trials touches it.
    pose: np.ndarray | None = None

    @classmethod
    def initial(cls, samples: int, n: int, p: int, theta0: list[float] | None = None,
                pose0: list[float] | None = None) -> Profiles:
        """Before the first trial: alpha 1, theta ``theta0`` at every sample (default 0),
        sigma and r 0; with ``pose0`` (the start pose), the pose at every sample."""
        return cls(
            alpha=np.ones(samples),
            theta=np.zeros((samples, p)) if theta0 is None else np.tile(np.asarray(theta0, dtype=np.float64),
                                                                         (samples, 1)),
            sigma=np.zeros((samples, n)),
            r=np.zeros((samples, n)),
            pose=None if pose0 is None else np.tile(np.asarray(pose0, dtype=np.float64), (samples, 1)),
        )

    def arrays(self) -> dict[str, np.ndarray]:
        """The learned profiles (not the pose)."""
        return {"alpha": self.alpha, "theta": self.theta, "sigma": self.sigma, "r": self.r}

    def copy(self) -> Profiles:
        return Profiles(**{k: v.copy() for k, v in self.arrays().items()}, reach=self.reach,
                        pose=None if self.pose is None else self.pose.copy())


def end_trial(profiles: Profiles, prev: Profiles, *, samples: int, written: int) -> None:
    """Keep this trial's learning for samples s < ``samples`` (the team's S_k) only:
    samples up to ``written`` that were computed beyond it get the previous
    iteration's profiles back, as for samples the trial never reached (section 7)."""
    for name, arr in profiles.arrays().items():
        if written > samples:
            arr[samples:written] = getattr(prev, name)[samples:written]


def hold_start(profiles: Profiles, executed: int) -> None:
    """The profiles at sample 0 take the values at sample 1, in place (``gains.hold_start``).

    Every trial starts aligned (A3): gamma(0) = 0 and delta(0) = 0, so the law never
    updates sample 0, and its torque there stays what the first trial had (no learned
    gravity or reference drive): a kick at the start of every trial, which the
    following samples must learn to undo. Sample 1 is the nearest that learns."""
    if executed > 1:
        for arr in profiles.arrays().values():
            arr[0] = arr[1]


def hold_hops(profiles: Profiles, executed: int, samples: int) -> None:
    """The profiles at samples 0 .. ``samples`` - 1 take the values at ``samples``, in
    place (``gains.hold_hops``: ``samples`` is a follower's hops from a leader, beyond
    the setting). Skipped unless the trial ran past ``samples``.

    A follower h hops from a leader reads, at sample s, estimates its neighbours made
    from states up to one sample older, so in the first h samples of a trial its
    gamma_hat still holds no leader's error, only its differences to its nearer
    neighbours: the profiles of those samples learn from an error relative to theirs,
    and what each hop leaves of it adds along a deep line. Sample h is the first that
    learns from its own gamma (docs/learning.md, "Deep graphs")."""
    if samples < 1 or executed <= samples:
        return
    for arr in profiles.arrays().values():
        arr[:samples] = arr[samples]


def start_line(profiles: Profiles, executed: int, samples: int, bound: float) -> None:
    """theta_hat at samples 0 .. ``samples`` - 1 continues the straight line through its
    values at ``samples`` and ``samples`` + 1, in place (``gains.start_line``, after
    ``hold_start``), clipped to +-``bound`` (``bounds.theta``). Skipped unless the trial
    ran at least ``samples`` + 2 samples.

    The trial's first samples are learned late: the error the torque of sample s
    makes shows at s + 1, the law learns sample s from the error at s, and nothing
    before sample 0 learns for it. On light wrists the theta of those samples, learned
    from that start transient, swung far from the following samples' (team 17 of the
    real-arm suite: 0.67 over 8 samples at 2 ms) and kept the transient going, trial
    after trial. The line through the samples just after the start is what a smooth
    profile would hold there (docs/learning.md, "The start of the trial")."""
    if samples < 1 or executed < samples + 2:
        return
    theta = profiles.theta
    for s in range(samples - 1, -1, -1):  # each sample, going back, continues the line of the two after it
        theta[s] = 2.0 * theta[s + 1] - theta[s + 2]
    np.clip(theta[:samples], -bound, bound, out=theta[:samples])


def extend(profiles: Profiles, executed: int) -> None:
    """Samples beyond ``executed`` take the profiles of its last sample, in place
    (``gains.extend``, after a trial longer than any before it).

    Samples that no trial has reached still hold the initial profiles (no learned
    dynamics, disturbance or reference drive): the first trial that runs into them
    saw its error jump back towards the first trial's there. The nearest learned
    sample is a better start: theta and alpha are constants of the arm, and sigma and
    r change little from one sample to the next."""
    if 0 < executed < len(profiles.alpha):
        for arr in profiles.arrays().values():
            arr[executed:] = arr[executed - 1]


def load_q_filter() -> None:
    """Import scipy.signal now (it takes about a second), not at the end of the first trial."""
    from scipy import signal  # noqa: F401


@functools.lru_cache(maxsize=8)
def _design(f_q: float, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    from scipy import signal as sps  # here, not at import: scipy.signal takes a second to load

    b, a = sps.butter(2, 2.0 * f_q * dt)
    return b, a, sps.lfilter_zi(b, a)


def q_filter(profiles: Profiles, executed: int, f_q: float, dt: float) -> None:
    """Zero-phase 2nd-order Butterworth low-pass of the executed part of each profile,
    in place (section 5b): scipy's ``filtfilt(b, a, x, axis=0)`` with ``b, a =
    butter(2, 2 f_q dt)``, computed by a compiled copy that gives its bits
    (``kernels.filtfilt_columns``; tests/test_law.py checks them against scipy).
    ``f_q = 0`` is the exact law (no filter)."""
    if f_q <= 0 or executed <= 30:
        return
    from . import kernels

    b, a, zi = _design(f_q, dt)
    for x in profiles.arrays().values():
        cols = x[:executed].reshape(executed, -1)  # a view: the filter writes the profile itself
        if cols.size == 0:
            continue
        if not np.may_share_memory(cols, x):
            raise ValueError("q_filter: a profile whose samples are not rows of one array (reshape would copy)")
        kernels.filtfilt_columns(b, a, zi, cols)
