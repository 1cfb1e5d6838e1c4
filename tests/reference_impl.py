"""An independent implementation of ALGORITHM.md, for checking the real one.

Written from the page alone, in a different style on purpose: one centralised
loop over the whole team with numpy arrays, np.linalg.solve for the dynamics, one
joint RK4 over (q, q', tau_l) for every agent, the paper's signals written as
formulas. It shares no code with dilic except the configuration it is given.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, filtfilt

PI = np.pi


def q0_fn(t):
    return np.array([0.27 + 0.27 * np.sin(0.5 * PI * t), 0.27 + 0.27 * np.cos(0.5 * PI * t)])


def q0d_fn(t):
    return np.array([0.27 * 0.5 * PI * np.cos(0.5 * PI * t), -0.27 * 0.5 * PI * np.sin(0.5 * PI * t)])


def q0dd_fn(t):
    w2 = (0.5 * PI) ** 2
    return np.array([-0.27 * w2 * np.sin(0.5 * PI * t), -0.27 * w2 * np.cos(0.5 * PI * t)])


def tau_e_fn(t):
    return np.array([2.5 * np.sin(0.5 * PI * t), 2.5 * np.sin(0.5 * PI * t)])


def d_fn(t):
    return np.array([0.1 * np.sin(4 * PI * t), 0.2 * np.cos(5 * PI * t)])


def dynamics_terms(p, q, qd):
    m, l, lc, I, g = p
    a, b = m * lc**2 + I, m * l * lc
    M = np.array([[a + m * l**2 + 2 * b * np.cos(q[1]), a + b * np.cos(q[1])], [a + b * np.cos(q[1]), a]])
    C = b * np.sin(q[1]) * np.array([[-qd[1], -(qd[0] + qd[1])], [qd[0], 0.0]])
    G = np.array([(m * lc + m * l) * g * np.cos(q[0]) + m * lc * g * np.cos(q[0] + q[1]),
                  m * lc * g * np.cos(q[0] + q[1])])
    return M, C, G


def Psi(q, qd, g=9.81):
    return np.array([
        [-np.sin(q[1]) * (2 * qd[0] * qd[1] + qd[1] ** 2), g * np.cos(q[0]), g * np.cos(q[0] + q[1])],
        [np.sin(q[1]) * qd[0] ** 2, 0.0, g * np.cos(q[0] + q[1])],
    ])


def arm_loop_gain(loop_arm, arm, eps, T, P1, *, leader, c, degree, d, estimate, eta_s, eta_r, eta_th):
    """The loop_gain that keeps alpha_max dt X at most loop_arm: loop_arm K / X, with X the
    largest eigenvalue of M^-1 S over the path q_0(t) + eps, t = 0, 0.01, ..., T, and K
    the first trial's P c (d + l) + Lambda."""
    KD, KP = 15.5, 7.5  # the first trial's impedance (k = 1 below)
    lam = (KD + np.sqrt(KD**2 - 4 * KP)) / 2
    w = (1.0 if leader else 2.0) if estimate else c * degree + c * d
    scalar = P1 * (c * degree + c * d) + lam + w * (eta_s + (0.0 if leader else eta_r))
    X = 0.0
    for t in np.linspace(0.0, T, int(round(T / 0.01)) + 1):
        q = q0_fn(t) + eps
        M, _, _ = dynamics_terms(arm, q, np.zeros(2))
        Y = Psi(q, np.zeros(2), arm[4])
        S = scalar * np.eye(2) + w * eta_th * Y @ Y.T
        X = max(X, float(np.max(np.linalg.eigvals(np.linalg.solve(M, S)).real)))
    return loop_arm * (P1 * c * degree + lam) / X


def run(*, N, edges, leaders, eps, arms, lengths, T, dt, P=lambda k: 10.0, f_q=10.0,
        eta_a=0.1, eta_th=0.1, eta_s=0.1, eta_r=10.0, normalise=False, loop_gain=None, qd_max=np.inf,
        q_max=np.inf, revert=False, backoff=1.0, estimate=False, hold_start=False, extend=False, loop_arm=None,
        hold_hops=0, leader_sigma_r=0.0):
    """Per iteration (the metrics, a list of per-agent dicts; the team's S_k; the series,
    a list of per-agent dicts) for the drawn S_k list; P(k) is the gain. ``edges``:
    (i, j) or (i, j, a_ij). The series of an agent: per executed sample its ``q``,
    ``gamma`` and ``tau`` ((S_k, 2)), and the profiles learned in the trial, over
    the whole T: ``alpha`` (S,), ``theta`` (S, 3), ``sigma`` and ``r`` (S, 2).

    ``normalise``: the law uses delta_i / (d_i + l_i). ``loop_gain``: alpha is bounded
    by loop_gain / ((P c_i (d_i + l_i) + Lambda) dt) in each trial. ``qd_max``, ``q_max``
    ((N, 2) or a number): a joint speed or angle beyond them after sample s ends the
    trial for the team with s samples (ALGORITHM.md section 7: learning up to there,
    the previous profiles beyond). ``revert``: after such a trial the profiles are
    those before it; ``backoff``: P of every later trial is multiplied by it.
    ``estimate``: the updates learn from gamma_hat, a leader's own gamma, a follower's
    the mean (weights a_ij) of gamma_hat_j (of the previous sample) + (gamma_i - gamma_j)
    over its neighbours one hop nearer a leader. ``hold_start``: after a trial the
    profiles of sample 0 are those of sample 1. ``extend``: after a trial longer than
    every one before, the samples beyond it take the profiles of its last sample.
    ``loop_arm``: agent i's loop_gain is at most loop_arm K_i / X_i (arm_loop_gain).
    ``hold_hops``: after a trial (and hold_start), a follower h > hold_hops hops from a
    leader gives its profiles of samples 0 .. h - 1 those of sample h (0: off).
    ``leader_sigma_r``: a leader's sigma learns at eta_s + leader_sigma_r eta_r (its loop bound counts it).
    """
    S = round(T / dt)
    A = np.zeros((N, N))
    for e in edges:
        i, j, w = (*e, 1.0) if len(e) == 2 else e
        A[i - 1, j - 1] = A[j - 1, i - 1] = w
    ldiag = np.array([1.0 if i + 1 in leaders else 0.0 for i in range(N)])
    degree = A.sum(axis=1) + ldiag  # d_i + l_i
    c = 1.0 / degree if normalise else np.ones(N)
    hop = np.full(N, -1)  # edges to the nearest leader, breadth first
    hop[ldiag > 0] = 0
    frontier = list(np.flatnonzero(ldiag > 0))
    while frontier:
        nxt = []
        for i in frontier:
            for j in np.flatnonzero(A[i]):
                if hop[j] < 0:
                    hop[j] = hop[i] + 1
                    nxt.append(j)
        frontier = nxt
    up = np.array([[A[i, j] if A[i, j] and hop[j] == hop[i] - 1 else 0.0 for j in range(N)] for i in range(N)])
    eps = np.asarray(eps, dtype=float)
    eta_si = [eta_s + leader_sigma_r * eta_r if ldiag[i] else eta_s for i in range(N)]  # each agent's sigma rate
    gains = np.full(N, loop_gain or 0.0)
    if loop_gain and loop_arm:
        for i in range(N):
            gains[i] = min(loop_gain, arm_loop_gain(
                loop_arm, arms[i], eps[i], T, P(1), leader=bool(ldiag[i]), c=c[i], degree=degree[i],
                d=A[i].sum(), estimate=estimate, eta_s=eta_si[i], eta_r=eta_r, eta_th=eta_th))
    alpha = np.ones((N, S))
    theta = np.zeros((N, S, 3))
    sigma = np.zeros((N, S, 2))
    rr = np.zeros((N, S, 2))
    out = []
    scale = 1.0  # backoff ** (trials that ended on a safety stop)
    reach = 0  # the longest trial so far (that learned)
    for k, S_k in enumerate(lengths, start=1):
        Pk = scale * P(k)
        KD, KP = 15.4 + 0.1 / k, 6.0 + 1.5 / k
        lam = (KD + np.sqrt(KD**2 - 4 * KP)) / 2
        gam = (KD - np.sqrt(KD**2 - 4 * KP)) / 2
        kf = 1.0
        q = np.array([q0_fn(0.0) + eps[i] for i in range(N)])
        qd = np.array([q0d_fn(0.0) for _ in range(N)])
        tl = np.zeros((N, 2))
        new = [alpha.copy(), theta.copy(), sigma.copy(), rr.copy()]
        gam_hist = [[] for _ in range(N)]
        tau_hist = [[] for _ in range(N)]
        q_hist = [[] for _ in range(N)]
        a_max = np.full(N, 20.0)
        if loop_gain:
            a_max = np.clip(gains / ((Pk * c * degree + lam) * dt), 0.1, 20.0)
        ran = S_k
        ghat_prev = np.zeros((N, 2))
        for s in range(S_k):
            t = s * dt
            taus = np.zeros((N, 2))
            ghat = np.zeros((N, 2))
            for i in range(N):
                delta = np.zeros(2)
                diff = {}
                for j in range(N):
                    if A[i, j]:
                        eij = eps[i] - eps[j]
                        diff[j] = (tl[i] - tl[j]) + (qd[i] - qd[j]) + lam * (q[i] - q[j] - eij)
                        delta += A[i, j] * diff[j]
                if ldiag[i]:
                    own = tl[i] + (qd[i] - q0d_fn(t)) + lam * (q[i] - q0_fn(t) - eps[i])
                    delta += own
                    ghat[i] = own
                else:
                    ghat[i] = sum(up[i, j] * (ghat_prev[j] + diff[j]) for j in diff) / up[i].sum()
                delta = c[i] * delta
                learn = ghat[i] if estimate else delta
                e = q[i] - q0_fn(t) - eps[i]
                gam_hist[i].append((qd[i] - q0d_fn(t)) + lam * e + tl[i])
                q_hist[i].append(q[i].copy())
                Y = Psi(q[i], qd[i], arms[i][4])
                th = np.clip(theta[i, s] - eta_th * Y.T @ learn, -20, 20)
                sg = np.clip(sigma[i, s] - eta_si[i] * learn, -20, 20)
                if ldiag[i]:
                    rho = q0dd_fn(t) + lam * q0d_fn(t)
                    r_new = rr[i, s]
                else:
                    r_new = np.clip(rr[i, s] - eta_r * learn, -50, 50)
                    rho = r_new
                te = tau_e_fn(t)
                tl_dot = kf * te - gam * tl[i]
                taubar = Pk * delta + lam * qd[i] + tl_dot - Y @ th - sg - rho
                al = np.clip(alpha[i, s] + eta_a * learn @ taubar, 0.1, a_max[i])
                new[0][i, s], new[1][i, s], new[2][i, s], new[3][i, s] = al, th, sg, r_new
                taus[i] = te - al * taubar
                tau_hist[i].append(taus[i])
            for i in range(N):
                def f(tt, x):
                    qq, vv, ll = x[:2], x[2:4], x[4:]
                    M, C, G = dynamics_terms(arms[i], qq, vv)
                    acc = np.linalg.solve(M, taus[i] - tau_e_fn(tt) + d_fn(tt) - C @ vv - G)
                    return np.concatenate([vv, acc, kf * tau_e_fn(tt) - gam * ll])
                x = np.concatenate([q[i], qd[i], tl[i]])
                k1 = f(t, x)
                k2 = f(t + dt / 2, x + dt / 2 * k1)
                k3 = f(t + dt / 2, x + dt / 2 * k2)
                k4 = f(t + dt, x + dt * k3)
                x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
                q[i], qd[i], tl[i] = x[:2], x[2:4], x[4:]
            ghat_prev = ghat
            if np.any(np.abs(qd) > qd_max) or np.any(q > q_max):  # a safety stop: the team's trial ends with s samples
                ran = s
                for arr, old in zip(new, (alpha, theta, sigma, rr)):
                    arr[:, s:S_k] = old[:, s:S_k]
                gam_hist = [h[:s] for h in gam_hist]
                tau_hist = [h[:s] for h in tau_hist]
                q_hist = [h[:s] for h in q_hist]
                break
        failed = ran < S_k
        S_k = ran
        if failed:
            scale *= backoff
        if failed and revert:
            new = [alpha, theta, sigma, rr]
        else:
            if f_q > 0 and S_k > 30:
                b, a = butter(2, 2 * f_q * dt)
                for arr in new:
                    for i in range(N):
                        arr[i, :S_k] = filtfilt(b, a, arr[i, :S_k], axis=0)
            if hold_start and S_k > 1:
                for arr in new:
                    arr[:, 0] = arr[:, 1]
            for i in range(N):
                h = int(hop[i])
                if hold_hops and h > hold_hops and S_k > h:
                    for arr in new:
                        arr[i, :h] = arr[i, h]
            if extend and reach < S_k < S:
                for arr in new:
                    arr[:, S_k:] = arr[:, S_k - 1:S_k]
            reach = max(reach, S_k)
        alpha, theta, sigma, rr = new
        rows = []
        series = [dict(q=np.array(q_hist[i]), gamma=np.array(gam_hist[i]), tau=np.array(tau_hist[i]),
                       alpha=alpha[i].copy(), theta=theta[i].copy(), sigma=sigma[i].copy(), r=rr[i].copy())
                  for i in range(N)]
        for i in range(N):
            g = np.array(gam_hist[i])
            tau = np.array(tau_hist[i])
            gn = np.linalg.norm(g, axis=1)
            rows.append(dict(
                gamma_l2=np.sqrt(dt * np.sum(gn**2)), gamma_rms=np.sqrt(np.mean(gn**2)),
                gamma_mean=gn.mean(), gamma_max=gn.max(),
                tau_l2=np.sqrt(dt * np.sum(np.linalg.norm(tau, axis=1) ** 2)),
            ))
        out.append((rows, S_k, series))
    return out
