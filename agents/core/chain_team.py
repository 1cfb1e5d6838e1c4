"""The team engine's trial for arms of any kinematic chain (a URDF arm on its own
model), compiled: the loop of :func:`kernels.team_trial` with each agent's regressor
and plant from ``chain`` instead of the paper's arm.

The same per-sample calls as the agent service makes for such an arm
(``arms.UrdfModel.regressor``, ``kernels.law_filter_sample``, ``arms.UrdfPlant.step``),
in the same order on the same numbers: the two engines give the same bits.

Array layouts: as :func:`kernels.team_trial`, and per agent i

    chains (N, n + 1, chain.CHAIN_COLS)  the packed chains (chain.ChainArrays.packed)
    works  (N, 2, n + 9, chain.work_cols(n))  scratch of the regressor (0) and the plant (1)
    cols   (N, pmax) int64, inv (N, pmax) the regressor's columns and their 1 / scale;
    p      (N,) int64                    agent i's parameters: its first p[i] columns
    theta  (N, S, pmax)                  profiles, padded past p[i] (never read there)
    Psi    (N, n, pmax), dn (N, 3, n)    scratch
    gains  (N, B, 5 [+ 2n], n)           sample s uses block s // gstep[i] (gstep (N,) int64;
                                         gstep[i] > S: block 0 for the trial)
"""

from __future__ import annotations

from numba import njit

from . import chain, kernels

_JIT = kernels._JIT

# The law inlined into the loop (numba's IR inlining: the same arithmetic, without the
# ~20 array arguments built and reference-counted per call); the services engine calls
# kernels.law_filter_sample itself. Inlining the regressor and the plant's step as well
# is faster still but costs ~90 s more of the first compile (docs/benchmarks.md).
_law_filter_sample = njit(inline="always", **_JIT)(kernels.law_filter_sample.py_func)


@njit(**_JIT)
def team_chain_trial(samples, X, Xn, ptr, nbr, w, wg, eps, lead, ref, tab, gains, gstep, rates, dt, alpha, theta, sigma, r,
                     traj, q_min, q_max, qd_max, codes, chains, works, cols, inv, p, Psi, dn):
    """A whole trial of a team of chain arms in lock-step (section 6, step 1): every
    agent's sample s from the states at t_s, then every agent advances. Stops after the
    first sample at which any agent breaches (``codes[i]`` as :func:`kernels.breach`;
    ``Xn`` then holds the next states); returns the samples every agent completed."""
    N = X.shape[0]
    for s in range(samples):
        for i in range(N):
            a, b, k = ptr[i], ptr[i + 1], p[i]
            Ps = Psi[i, :, :k]
            q, qd = X[i, 0], X[i, 1]
            chain.regressor_columns(chains[i], q, qd, cols[i, :k], inv[i, :k], Ps, works[i, 0])
            _law_filter_sample(s, X, i, nbr[a:b], w[a:b], wg[a:b], eps[a:b], lead[i], ref[i], tab[i],
                               gains[i, s // gstep[i]], rates[i], dt, Ps, alpha[i], theta[i], sigma[i], r[i], traj[i],
                               Xn[i], dn[i])
            chain.chain_rk4(chains[i], dt, s, q, qd, traj[i, s, 3], tab[i], Xn[i, 0], Xn[i, 1], works[i, 1])
        stop = False
        for i in range(N):
            codes[i] = kernels.breach(Xn[i, 0], Xn[i, 1], traj[i, s, 3], q_min[i], q_max[i], qd_max[i])
            stop = stop or codes[i] != 0
        if stop:
            return s
        X[:] = Xn
    return samples
