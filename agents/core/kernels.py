"""The law, the paper's 2-link plant and the tau_l filter, compiled once (numba).

One implementation of the per-sample arithmetic (ALGORITHM.md section 6), with
two drivers: the agent service calls :func:`two_link_sample` once per sample of
a distributed run, and the team engine (``dilic.agents.services.team``) calls the same
function in a compiled loop over samples and agents. Same code, same operation
order, no fastmath: the two drivers give the same bits, and so do plain Python
floats evaluating the same expressions (``tests/test_kernels.py``).

The law is written for any n joints and p regressor parameters; only
:func:`two_link_regressor` and :func:`two_link_rk4` know the paper's arm. Another
arm's agent calls :func:`law_filter_sample` with the regressor of its model and
steps its plant itself (``dilic.agents.core.arms``): the same law, the same bits.

Array layouts (float64 unless said):

    X      (M, 4, n)  states (q, q', tau_l) of an agent and its neighbours at t_s, and
                      each one's estimate of its impedance error gamma at t_{s-1}
                      (gamma_hat, carried in its state message); ``me`` is the
                      agent's own row, ``nbr`` (m,) int64 its neighbours' rows, in
                      the order of ``w``, ``wg`` and ``eps``
    w      (m,)       a_ij;  eps (m, n) eps_ij [rad]
    wg     (m,)       a_ij for the neighbours one hop nearer a leader, else 0: whose
                      estimates a follower's own is made from
    lead   (1 + n,)   [l_i, eps_i0...]; l_i = 0 for a follower
    ref    (S, 3, n)  a leader's q_0(t_s), q_0'(t_s), r_i(t_s); (0, 3, n) for a follower
    tab    (2S+1, 2, n) per half-sample t_h = h dt / 2: the measured tau_e and the
                      plant's net external torque d - tau_e
    gains  (5, n)     Lambda, Gamma, K_F, P (diagonals), and the input scale D: the law
                      sees the arm through D^-1 (its torque is D times the paper's,
                      its regressor D^-1 Psi); D = 1 is the paper's law. (5 + 2n, n)
                      with a full D: rows 5..5+n hold D, rows 5+n..5+2n its inverse
    rates  (12,)      eta_alpha, eta_theta, eta_sigma, eta_r, alpha_min, alpha_max,
                      theta bound, sigma bound, r bound, the scale c_i of delta in
                      the law (1 for the paper's law; 1 / (d_i + l_i) normalised),
                      1 to learn from gamma_hat instead of c_i delta (0: the paper's),
                      and 1 when D is a full matrix (gains' rows 5.. hold D, then D^-1)
    arm    (6,)       two-link constants a, b, m l^2, (m lc + m l) g, m lc g, g
    alpha (S,), theta (S, p), sigma (S, n), r (S, n): this iteration's profiles,
                      holding the previous iteration's values where not yet written
    traj   (S_k, 5, n) per executed sample: q, q', tau_l at t_s, tau, delta
    out    (4, n)     the next q, q', tau_l, and gamma_hat at t_s
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# IEEE arithmetic in the written order (no fastmath), a division by zero gives
# inf or nan like numpy instead of raising, and the machine code is cached on disk.
_JIT = dict(cache=True, nogil=True, error_model="numpy")


@njit(inline="always", **_JIT)
def _clip(x: float, lo: float, hi: float) -> float:
    # The saturation P(.): a NaN goes to lo (as the written-out law always did).
    return x if lo <= x <= hi else (hi if x > hi else lo)


@njit(inline="always", **_JIT)
def law_sample(s, X, me, nbr, w, wg, eps, lead, ref, Psi, te, gains, rates, alpha, theta, sigma, r, tau, delta, dn,
               ghat):
    """Steps 2-9 of section 6 at sample s for any n, p: writes tau (n,) N m,
    delta (n,) rad/s, gamma_hat (n,) rad/s, and this iteration's profiles at s.

    ``Psi`` (n, p) is the regressor at the agent's own (q, q'); ``te`` (n,) the
    measured tau_e(t_s). Steps 3-7 learn from ``dn[0]`` (n,): c_i delta (``rates[9]``;
    c_i = 1 is the paper's law, and multiplying by 1 changes no bit), or gamma_hat
    when ``rates[10]`` is 1; the feedback of step 6 is P c_i delta either way.
    ``dn`` (3, n) is scratch.

    The input scale D: the diagonal ``gains[4]``, or with ``rates[11]`` = 1 the full
    (n, n) matrix ``gains[5:5 + n]`` with its inverse ``gains[5 + n:5 + 2n]``: the
    law's torque is D times the paper's, and it sees the regressor as D^-1 Psi.

    gamma_hat, the agent's estimate of its own gamma_i: a leader computes gamma_i
    itself (it knows q_0 and eps_i0). A follower knows gamma_i - gamma_j exactly for
    each neighbour (the term of delta_i that neighbour contributes, z_ij), so it takes
    the a_ij-weighted mean of gamma_hat_j + z_ij over its neighbours one hop nearer a
    leader; gamma_hat_j is the one j computed at the previous sample, so the
    estimate lags gamma_i by one sample per hop.
    """
    n, p = Psi.shape
    lam, gam, kf, P, D = gains[0], gains[1], gains[2], gains[3], gains[4]
    e_a, e_th, e_sg, e_r = rates[0], rates[1], rates[2], rates[3]
    a_lo, a_hi, b_th, b_sg, b_r, c = rates[4], rates[5], rates[6], rates[7], rates[8], rates[9]
    q, qd, tl = X[me, 0], X[me, 1], X[me, 2]
    leader = lead[0] != 0.0
    use_ghat = rates[10] != 0.0
    full = rates[11] != 0.0
    g = dn[0]
    # delta_i, eq. 15, and gamma_hat_i
    for j in range(n):
        d = 0.0
        num = 0.0
        den = 0.0
        for k in range(nbr.shape[0]):
            y = X[nbr[k]]
            z = (tl[j] - y[2, j]) + (qd[j] - y[1, j]) + lam[j] * (q[j] - y[0, j] - eps[k, j])  # gamma_i - gamma_j
            d += w[k] * z
            num += wg[k] * (y[3, j] + z)
            den += wg[k]
        if leader:
            z = tl[j] + (qd[j] - ref[s, 1, j]) + lam[j] * (q[j] - ref[s, 0, j] - lead[1 + j])  # gamma_i itself
            d += lead[0] * z
            ghat[j] = z
        else:
            ghat[j] = num / den if den > 0.0 else 0.0
        delta[j] = d
        g[j] = ghat[j] if use_ghat else c * d
    # 3. theta = sat(theta_prev - eta_theta Psi^T delta), Psi seen through D^-1 (a
    #    division by D = 1 changes no bit)
    if full:
        u = dn[1]  # D^-T g: (D^-1 Psi)^T g = Psi^T (D^-T g)
        for i in range(n):
            acc = gains[5 + n, i] * g[0]
            for m in range(1, n):
                acc += gains[5 + n + m, i] * g[m]
            u[i] = acc
        for k in range(p):
            acc = Psi[0, k] * u[0]
            for i in range(1, n):
                acc += Psi[i, k] * u[i]
            theta[s, k] = _clip(theta[s, k] - e_th * acc, -b_th, b_th)
    else:
        for k in range(p):
            acc = Psi[0, k] / D[0] * g[0]
            for i in range(1, n):
                acc += Psi[i, k] / D[i] * g[i]
            theta[s, k] = _clip(theta[s, k] - e_th * acc, -b_th, b_th)
    # 4.-5. sigma = sat(sigma_prev - eta_sigma delta); rho = r_i(t) or the learned r
    for j in range(n):
        sigma[s, j] = _clip(sigma[s, j] - e_sg * g[j], -b_sg, b_sg)
        if not leader:
            r[s, j] = _clip(r[s, j] - e_r * g[j], -b_r, b_r)
    # 6. taubar = P delta + Lambda q' + tau_l' - Psi theta - sigma - rho, with
    #    tau_l' = K_F tau_e - Gamma tau_l (tau holds taubar until step 9)
    if full:
        pth = dn[1]  # Psi theta, then seen through D^-1
        for j in range(n):
            acc = Psi[j, 0] * theta[s, 0]
            for k in range(1, p):
                acc += Psi[j, k] * theta[s, k]
            pth[j] = acc
    dtb = 0.0
    for j in range(n):
        if full:
            pt = gains[5 + n + j, 0] * pth[0]
            for m in range(1, n):
                pt += gains[5 + n + j, m] * pth[m]
        else:
            pt = Psi[j, 0] / D[j] * theta[s, 0]
            for k in range(1, p):
                pt += Psi[j, k] / D[j] * theta[s, k]
        rho = ref[s, 2, j] if leader else r[s, j]
        b = P[j] * (c * delta[j]) + lam[j] * qd[j] + (kf[j] * te[j] - gam[j] * tl[j]) - pt - sigma[s, j] - rho
        tau[j] = b
        dtb = g[j] * b if j == 0 else dtb + g[j] * b
    # 7.-8. alpha = clip(alpha_prev + eta_alpha delta^T taubar)
    a = _clip(alpha[s] + e_a * dtb, a_lo, a_hi)
    alpha[s] = a
    # 9. tau = tau_e - alpha D taubar
    if full:
        tb = dn[2]
        for j in range(n):
            tb[j] = tau[j]
        for j in range(n):
            acc = gains[5 + j, 0] * tb[0]
            for m in range(1, n):
                acc += gains[5 + j, m] * tb[m]
            tau[j] = te[j] - a * acc
    else:
        for j in range(n):
            tau[j] = te[j] - a * tau[j] * D[j]


@njit(**_JIT)
def two_link_regressor(g, q, qd, Psi):
    """Psi(q, q') (2, 3) of the paper's arm, with C q' + G = Psi theta (property P2)."""
    _regressor_trig(g, math.sin(q[1]), math.cos(q[0] + q[1]), math.cos(q[0]), qd, Psi)


@njit(inline="always", **_JIT)
def _regressor_trig(g, s2, c12, c1, qd, Psi):
    gc12 = g * c12
    Psi[0, 0] = -s2 * (2.0 * qd[0] * qd[1] + qd[1] * qd[1])
    Psi[0, 1] = g * c1
    Psi[0, 2] = gc12
    Psi[1, 0] = s2 * qd[0] * qd[0]
    Psi[1, 1] = 0.0
    Psi[1, 2] = gc12


@njit(**_JIT)
def _accel(arm, q1, q2, v1, v2, u1, u2):
    # q'' = M^-1 (u - C q' - G) for the net torque u, the 2x2 solve written out
    return _accel_trig(arm, math.cos(q2), math.sin(q2), math.cos(q1 + q2), math.cos(q1), v1, v2, u1, u2)


@njit(inline="always", **_JIT)
def _accel_trig(arm, c2, s2, c12, c1, v1, v2, u1, u2):
    # _accel with cos q2, sin q2, cos(q1 + q2), cos q1 given
    a, b = arm[0], arm[1]
    h = b * s2
    gc12 = arm[4] * c12
    m11 = a + arm[2] + 2.0 * b * c2
    m12 = a + b * c2
    r1 = u1 - (-h * v2 * v1 - h * (v1 + v2) * v2 + arm[3] * c1 + gc12)
    r2 = u2 - (h * v1 * v1 + gc12)
    det = m11 * a - m12 * m12
    return (a * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


@njit(**_JIT)
def two_link_rk4(arm, dt, s, q, qd, tau, tab, qn, qdn):
    """(q, q') at t_{s+1} into qn, qdn from (q, q') at t_s, tau held over the step
    (section 6, step 10), with the net external torque of ``tab`` at t, t + dt/2, t + dt."""
    q1, q2 = q[0], q[1]
    _rk4_trig(arm, dt, s, q, qd, tau, tab, qn, qdn, math.cos(q2), math.sin(q2), math.cos(q1 + q2), math.cos(q1))


@njit(inline="always", **_JIT)
def _rk4_trig(arm, dt, s, q, qd, tau, tab, qn, qdn, c2, s2, c12, c1):
    # two_link_rk4 with the first stage's trigonometry given (the regressor computed it)
    h = 0.5 * dt
    n0, nh, n1 = tab[2 * s, 1], tab[2 * s + 1, 1], tab[2 * s + 2, 1]
    t1, t2 = tau[0], tau[1]
    q1, q2, v1, v2 = q[0], q[1], qd[0], qd[1]
    a1, a2 = _accel_trig(arm, c2, s2, c12, c1, v1, v2, t1 + n0[0], t2 + n0[1])
    b1, b2 = _accel(arm, q1 + h * v1, q2 + h * v2, v1 + h * a1, v2 + h * a2, t1 + nh[0], t2 + nh[1])
    c1, c2 = _accel(arm, q1 + h * (v1 + h * a1), q2 + h * (v2 + h * a2), v1 + h * b1, v2 + h * b2,
                    t1 + nh[0], t2 + nh[1])
    d1, d2 = _accel(arm, q1 + dt * (v1 + h * b1), q2 + dt * (v2 + h * b2), v1 + dt * c1, v2 + dt * c2,
                    t1 + n1[0], t2 + n1[1])
    # position stages: k1 = v, k2 = v + h a, k3 = v + h b, k4 = v + dt c
    k = dt / 6.0
    qn[0] = q1 + k * (v1 + 2.0 * (v1 + h * a1) + 2.0 * (v1 + h * b1) + (v1 + dt * c1))
    qn[1] = q2 + k * (v2 + 2.0 * (v2 + h * a2) + 2.0 * (v2 + h * b2) + (v2 + dt * c2))
    qdn[0] = v1 + k * (a1 + 2.0 * b1 + 2.0 * c1 + d1)
    qdn[1] = v2 + k * (a2 + 2.0 * b2 + 2.0 * c2 + d2)


@njit(inline="always", **_JIT)
def filter_rk4(gains, dt, s, tl, tab, tln):
    """One RK4 step of tau_l' = K_F tau_e - Gamma tau_l (eq. 11) into tln, with tau_e
    at t, t + dt/2, t + dt. Separate from the plant (it does not depend on q): the
    same arithmetic as a joint RK4 step of (q, q', tau_l)."""
    h, wk = 0.5 * dt, dt / 6.0
    gam, kf = gains[1], gains[2]
    for j in range(tl.shape[0]):
        f, g, x = kf[j], gam[j], tl[j]
        a, b, c = f * tab[2 * s, 0, j], f * tab[2 * s + 1, 0, j], f * tab[2 * s + 2, 0, j]
        k1 = a - g * x
        k2 = b - g * (x + h * k1)
        k3 = b - g * (x + h * k2)
        k4 = c - g * (x + dt * k3)
        tln[j] = x + wk * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@njit(inline="always", **_JIT)
def two_link_sample(s, X, me, nbr, w, wg, eps, lead, ref, tab, gains, rates, arm, dt, alpha, theta, sigma, r, traj,
                    out, work):
    """One whole sample of one agent with the paper's arm: the law (steps 2-9), the
    plant's RK4 step and the filter's (step 10). Writes traj[s] (5, n) = q, q',
    tau_l at t_s, tau, delta, and the next q, q', tau_l and gamma_hat into ``out`` (4, n);
    ``work`` (5, 3) is scratch (Psi, then the law's)."""
    q, qd, row = X[me, 0], X[me, 1], traj[s]
    for j in range(q.shape[0]):
        row[0, j], row[1, j], row[2, j] = q[j], qd[j], X[me, 2, j]
    Psi = work[:2]
    # sin q2, cos(q1 + q2), cos q1 serve the regressor and the plant's first RK4 stage
    s2, c12, c1 = math.sin(q[1]), math.cos(q[0] + q[1]), math.cos(q[0])
    _regressor_trig(arm[5], s2, c12, c1, qd, Psi)
    law_sample(s, X, me, nbr, w, wg, eps, lead, ref, Psi, tab[2 * s, 0], gains, rates,
               alpha, theta, sigma, r, row[3], row[4], work[2:, :2], out[3])
    _rk4_trig(arm, dt, s, q, qd, row[3], tab, out[0], out[1], math.cos(q[1]), s2, c12, c1)
    filter_rk4(gains, dt, s, X[me, 2], tab, out[2])


@njit(**_JIT)
def law_filter_sample(s, X, me, nbr, w, wg, eps, lead, ref, tab, gains, rates, dt, Psi, alpha, theta, sigma, r, traj,
                      out, dn):
    """The law (steps 2-9) and the filter's RK4 step of one agent at sample s, for any
    arm: ``Psi`` (n, p) is its regressor at its own (q, q'), computed by its model; the
    plant's step is the caller's (``dilic.agents.core.arms``). Writes traj[s] as
    :func:`two_link_sample`, the next tau_l and gamma_hat into out[2] and out[3];
    ``dn`` (3, n) is scratch."""
    q, qd, row = X[me, 0], X[me, 1], traj[s]
    for j in range(q.shape[0]):
        row[0, j], row[1, j], row[2, j] = q[j], qd[j], X[me, 2, j]
    law_sample(s, X, me, nbr, w, wg, eps, lead, ref, Psi, tab[2 * s, 0], gains, rates,
               alpha, theta, sigma, r, row[3], row[4], dn, out[3])
    filter_rk4(gains, dt, s, X[me, 2], tab, out[2])


@njit(**_JIT)
def rk4_stage(k, dt, q, qd, acc, tau, net, qs, vs, us):
    """The state and net torque of RK4 stage k + 1 (k = 0, 1, 2, from stage k's
    acceleration ``acc``) of a plant whose accelerations come from elsewhere (a URDF
    arm's ABA), with tau held and the net external torque ``net`` of that stage;
    stage k = -1 writes stage 1's (the state itself). ``qs``, ``vs`` hold stage k's state
    on entry (k >= 0) and stage k + 1's on return; ``us`` its torque."""
    h = dt if k == 2 else 0.5 * dt
    for j in range(q.shape[0]):
        if k < 0:
            qs[j], vs[j] = q[j], qd[j]
        else:
            # position stages: k1 = v, k2 = v + h a1, k3 = v + h a2 (the previous stage's velocity)
            qs[j], vs[j] = q[j] + h * vs[j], qd[j] + h * acc[j]
        us[j] = tau[j] + net[j]


@njit(**_JIT)
def rk4_combine(dt, q, qd, a1, a2, a3, a4, qn, qdn):
    """The RK4 step from its four stage accelerations, in the order of :func:`_rk4_trig`."""
    h, k = 0.5 * dt, dt / 6.0
    for j in range(q.shape[0]):
        v = qd[j]
        qn[j] = q[j] + k * (v + 2.0 * (v + h * a1[j]) + 2.0 * (v + h * a2[j]) + (v + dt * a3[j]))
        qdn[j] = v + k * (a1[j] + 2.0 * a2[j] + 2.0 * a3[j] + a4[j])


@njit(**_JIT)
def take_columns(Y, cols, inv, Psi):
    """Psi = Y[:, cols] * inv (the base-parameter columns of a regressor, scaled)."""
    for i in range(Psi.shape[0]):
        for k in range(cols.shape[0]):
            Psi[i, k] = Y[i, cols[k]] * inv[k]


@njit(**_JIT)
def mujoco_in(q, qd, tau, net, qpos, qvel, qfrc):
    """A MuJoCo plant's inputs: the measured state, and tau + the net external torque."""
    for j in range(q.shape[0]):
        qpos[j], qvel[j], qfrc[j] = q[j], qd[j], tau[j] + net[j]


@njit(**_JIT)
def mujoco_out(qpos, qvel, qn, qdn):
    for j in range(qn.shape[0]):
        qn[j], qdn[j] = qpos[j], qvel[j]


@njit(inline="always", **_JIT)
def breach(q, qd, tau, q_min, q_max, qd_max):
    """0 if the next state is finite and inside the joint limits, 1 if it (or the
    torque) is not finite (diverged), 2 if it is beyond a limit (a safety stop)."""
    n = q.shape[0]
    x = q[0]
    for j in range(1, n):
        x += q[j]
    for j in range(n):
        x += qd[j]
    for j in range(n):
        x += tau[j]
    if not x - x == 0.0:  # inf - inf and nan - nan are nan
        return 1
    for j in range(n):
        if not (q_min[j] <= q[j] <= q_max[j] and -qd_max[j] <= qd[j] <= qd_max[j]):
            return 2
    return 0


@njit(**_JIT)
def team_trial(samples, X, Xn, ptr, nbr, w, wg, eps, lead, ref, tab, gains, gstep, rates, arm, dt, alpha, theta, sigma,
               r, traj, q_min, q_max, qd_max, codes):
    """A whole trial of a team of 2-link agents in lock-step: every agent's sample s
    from the states at t_s, then every agent advances (section 6, step 1).

    Per agent i (first axis of each array): neighbours ``nbr[ptr[i]:ptr[i + 1]]``
    (rows of X) with ``w``, ``wg`` and ``eps`` alike, and its tables as in
    :func:`two_link_sample`, its gains (B, 5 [+ 2n], n): sample s uses block
    s // gstep[i] (gstep (N,) int64; gstep[i] > samples: its block 0 for the trial;
    the input scale along a path: one per gstep[i] samples). Stops after the first
    sample at which any agent breaches (``codes[i]`` as :func:`breach`; ``Xn`` then
    holds the next states); returns the samples every agent completed.
    """
    N = X.shape[0]
    work = np.empty((5, 3))
    for s in range(samples):
        for i in range(N):
            a, b = ptr[i], ptr[i + 1]
            two_link_sample(s, X, i, nbr[a:b], w[a:b], wg[a:b], eps[a:b], lead[i], ref[i], tab[i],
                            gains[i, s // gstep[i]], rates[i], arm[i], dt,
                            alpha[i], theta[i], sigma[i], r[i], traj[i], Xn[i], work)
        stop = False
        for i in range(N):
            codes[i] = breach(Xn[i, 0], Xn[i, 1], traj[i, s, 3], q_min[i], q_max[i], qd_max[i])
            stop = stop or codes[i] != 0
        if stop:
            return s
        X[:] = Xn
    return samples


@njit(inline="always", **_JIT)
def _df2t(xn, c, z0, z1, b0, b1, b2, a1, a2):
    """One step of scipy's lfilter (direct form II transposed, 2nd order) on column c."""
    yn = z0[c] + b0 * xn
    z0[c] = z1[c] + xn * b1 - yn * a1
    z1[c] = xn * b2 - yn * a2
    return yn


@njit(**_JIT)
def filtfilt_columns(b, a, zi, X):
    """``X[:] = scipy.signal.filtfilt(b, a, X, axis=0)`` for a 2nd-order filter (len(b) =
    len(a) = 3, a[0] = 1), with its defaults (odd padding of 9 samples, initial states
    ``zi`` from ``lfilter_zi`` scaled by the first value of each pass), the same bits:
    the same direct-form-II-transposed steps as scipy's lfilter, the columns'
    recurrences interleaved. In place on X (S, m), S > 9 (section 5b's Q-filter); the
    padded sequence is read from X as it goes, and the backward pass writes X."""
    S, m = X.shape
    n = 9
    L = S + 2 * n
    y = np.empty((L, m))  # the forward pass over the padded sequence
    z0 = np.empty(m)
    z1 = np.empty(m)
    b0, b1, b2, a1, a2 = b[0], b[1], b[2], a[1], a[2]
    for c in range(m):
        x0 = 2 * X[0, c] - X[n, c]  # the padded sequence's first value
        z0[c] = zi[0] * x0
        z1[c] = zi[1] * x0
    for k in range(n):  # odd extension before the start, as scipy's odd_ext
        for c in range(m):
            y[k, c] = _df2t(2 * X[0, c] - X[n - k, c], c, z0, z1, b0, b1, b2, a1, a2)
    for k in range(S):
        for c in range(m):
            y[n + k, c] = _df2t(X[k, c], c, z0, z1, b0, b1, b2, a1, a2)
    for k in range(n):  # and after the end
        for c in range(m):
            y[n + S + k, c] = _df2t(2 * X[S - 1, c] - X[S - 2 - k, c], c, z0, z1, b0, b1, b2, a1, a2)
    for c in range(m):  # backward: the reversed sequence, forward, reversed back
        z0[c] = zi[0] * y[L - 1, c]
        z1[c] = zi[1] * y[L - 1, c]
    for k in range(L - 1, n + S - 1, -1):  # the padding after the end
        for c in range(m):
            _df2t(y[k, c], c, z0, z1, b0, b1, b2, a1, a2)
    for k in range(n + S - 1, n - 1, -1):  # the trial's samples; the padding before them is not needed
        for c in range(m):
            X[k - n, c] = _df2t(y[k, c], c, z0, z1, b0, b1, b2, a1, a2)
