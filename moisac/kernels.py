"""Compiled loops (numba) behind `physics.SlotEvaluator` and `mdp.BatchMDP.step`: one slot of one copy
at a time, so a copy's numbers depend on its own inputs only, bit for bit, whatever the batch.

Arrays are batch last, as the evaluator holds them (``(..., Bp)``, copy ``b`` in the last index).
Nothing here knows a scenario, a solver or the MDP's state: arrays in, arrays out. The equations are
those of `physics` (Eqs. 1-14, 16) and `mdp` (Eqs. 15, 24); `physics.SlotEvaluator` explains the
factorisation of the IRS path that `_slot` uses (H_br is rank one, so the IRS sums are UPA sums).

Compiled on first use and cached on disk (``cache=True``, numba's cache directory); ``NUMBA_DISABLE_JIT=1``
runs the same code as plain Python (slow, for debugging).
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["evaluate", "direct_links", "move", "mdp_step"]

_jit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")


# exp(j x) = TAB[m mod NT] * exp(j h r) with x = (m + r) h, h = 2 pi / NT, |r| <= 1/2: |h r| <= 1.9e-4, so
# cos(h r) = 1 - (h r)^2 / 2 and sin(h r) = h r - (h r)^3 / 6 are exact to 6e-17. TAB is rounded from
# extended precision where the platform has it. Agrees with cos x + j sin x to |x| 1e-16 + 3e-16, several
# times cheaper than a libm cos and sin (the evaluation's main cost otherwise).
_NT = 16384
_TAB_ANG = np.arange(_NT, dtype=np.longdouble) * (8 * np.arctan(np.longdouble(1)) / _NT)
_TAB = np.cos(_TAB_ANG).astype(float) + 1j * np.sin(_TAB_ANG).astype(float)
del _TAB_ANG
_TURN = _NT / (2 * np.pi)
_H = 2 * np.pi / _NT
_C1, _S2 = -_H ** 2 / 2, -_H ** 3 / 6
_SQRT_HALF = math.sqrt(0.5)  # CN(0, 1) = (x + j y) / sqrt(2)


@_jit
def _cis(x):
    """exp(j x) by the table above, for finite x with |x| < 2^52 / NT (NaN gives NaN)."""
    u = x * _TURN
    m = np.rint(u)
    r = u - m
    z = r * r
    e = _TAB[np.int64(m) & (_NT - 1)]
    return e * complex(z * _C1 + 1.0, (z * _S2 + _H) * r)


@_jit
def _slot(b, Lx, Ly, q_b, q_r, targets, expo, L0, sqrt_L0, theta, W, wp, use_nlos, nlos, los, f, noise,
          ph, Z, V, R):
    """(R^U, G) of copy b (`physics.SlotEvaluator`, whose inputs these are; ``wp`` the scale of W's
    power). ``ph (2T+1,)``, ``Z (max(Lx, Ly, M, 2), 2T+1)``, ``V (L,)``, ``R (T, M)`` complex: scratch."""
    T = targets.shape[0]
    N = T - 1
    M = W.shape[0]
    # Geometry: BS -> IRS, then IRS -> user t / target; pi k_x, pi k_y of each (Eqs. 2, 4, 14).
    dx0 = q_r[0, b] - q_b[0, b]
    dy0 = q_r[1, b] - q_b[1, b]
    dz0 = q_r[2, b] - q_b[2, b]
    d2_0 = dx0 * dx0 + dy0 * dy0 + dz0 * dz0
    ip0 = math.pi / math.sqrt(d2_0)
    kx0, ky0 = dx0 * ip0, dy0 * ip0
    amp0 = d2_0 ** expo[0, b]  # d_br^(-iota_br/2)
    for t in range(T):
        dx = targets[t, 0, b] - q_r[0, b]
        dy = targets[t, 1, b] - q_r[1, b]
        dz = targets[t, 2, b] - q_r[2, b]
        d2 = dx * dx + dy * dy + dz * dz
        ip = math.pi / math.sqrt(d2)
        ph[2 * t] = dx * ip + kx0
        ph[2 * t + 1] = dy * ip + ky0
        if t < N:
            R[t, 0] = d2 ** expo[1 + t, b]  # d_ru_t^(-iota_ru/2), kept in R[t, 0] until used
    ph[2 * T] = kx0
    # Powers z^0..z^(Lp-1) of the 2T + 1 phasors: the UPA's x and y steps for each t, conj(alpha_b).
    for j in range(2 * T + 1):
        z = _cis(ph[j])
        Z[0, j] = 1.0
        Z[1, j] = z
        for m in range(2, Z.shape[0]):
            Z[m, j] = Z[m - 1, j] * z
    for l in range(Lx * Ly):
        V[l] = _cis(theta[l, b])  # e^{j theta_l}
    # S_t = sum_ly zy_t^ly sum_lx zx_t^lx e^{j theta[lx Ly + ly]} (Eqs. 7, 14).
    sb = sqrt_L0[b] * amp0  # sqrt(beta_br)
    lb = L0[b] * amp0
    for t in range(T):
        S = 0j
        for ly in range(Ly):
            acc = 0j
            for lx in range(Lx):
                acc += Z[lx, 2 * t] * V[lx * Ly + ly]
            S += acc * Z[ly, 2 * t + 1]
        if t < N:
            aS = S * (R[t, 0].real * lb)  # sqrt(beta_br) s_t S_t
            for m in range(M):
                h = los[t, m, b]
                if use_nlos:
                    h += nlos[t, m, b].conjugate() * f[t, b]
                R[t, m] = h + aS * Z[m, 2 * T]  # h~_t (Eq. 7)
        else:
            g = S * sb
            for m in range(M):
                R[t, m] = Z[m, 2 * T] * g  # sqrt(beta_br) S_g conj(alpha_b) (Eq. 14)
    # |h~_n w_i|^2 and |b^H Phi H_br w_i|^2; SINR (Eq. 11), R^U (Eq. 10), G (Eq. 14).
    rate = 0.0
    for n in range(N):
        sig = 0.0
        tot = 0.0
        for i in range(N):
            y = 0j
            for m in range(M):
                y += R[n, m] * W[m, i, b]
            p = (y.real * y.real + y.imag * y.imag) * wp
            tot += p
            if i == n:
                sig = p
        rate += math.log2(sig / (tot - sig + noise[b]) + 1.0)
    G = 0.0
    for i in range(N):
        y = 0j
        for m in range(M):
            y += R[N, m] * W[m, i, b]
        G += (y.real * y.real + y.imag * y.imag) * wp
    return rate, G


@_jit
def _move(x0, y0, v, yaw, t_d, x_max, y_max):
    """Eq. 15 for one UAV at (x0, y0), speed v, yaw: its new (x, y), clipped to [0, x_max] x [0, y_max],
    and the violation (1.0 when clipped, else 0.0)."""
    step = v * t_d
    x = x0 + step * math.cos(yaw)
    y = y0 + step * math.sin(yaw)
    cx = min(max(x, 0.0), x_max)
    cy = min(max(y, 0.0), y_max)
    return cx, cy, 1.0 if (cx != x or cy != y) else 0.0


@_jit
def move(qr, v, yaw, t_d, area, out):
    """Eq. 15 for K UAVs (`_move`): ``qr (3, K)`` (read), ``v, yaw, t_d (K,)``, ``area (2, K)`` ->
    ``out (3, K)``: the clipped x, y and the violation."""
    for k in range(qr.shape[1]):
        out[0, k], out[1, k], out[2, k] = _move(qr[0, k], qr[1, k], v[k], yaw[k], t_d[k], area[0, k], area[1, k])


@_jit
def evaluate(B, Lx, Ly, q_b, q_r, targets, expo, L0, sqrt_L0, theta, W, w_power, use_w_power, use_nlos,
             nlos, los, f, noise):
    """``(R^U (B,), G (B,))`` float64 of copies 0..B-1 (`physics.SlotEvaluator.__call__`)."""
    T = targets.shape[0]
    M = W.shape[0]
    ph = np.empty(2 * T + 1)
    Z = np.empty((max(Lx, Ly, M, 2), 2 * T + 1), dtype=np.complex128)
    R = np.empty((T, M), dtype=np.complex128)
    V = np.empty(Lx * Ly, dtype=np.complex128)
    rate, G = np.empty(B), np.empty(B)
    for b in range(B):
        wp = w_power[b] if use_w_power else 1.0
        rate[b], G[b] = _slot(b, Lx, Ly, q_b, q_r, targets, expo, L0, sqrt_L0, theta, W, wp, use_nlos, nlos,
                              los, f, noise, ph, Z, V, R)
    return rate, G


@_jit
def direct_links(B, q_b, targets, L0, iota_bu, c_los, c_nlos, los, f):
    """The direct links' parts (Eq. 1) of the users ``targets[:N]``, copies 0..B-1, into ``los (N, M, Bp)``
    (``sqrt(L0/d^iota_bu) sqrt(eta/(eta+1)) conj(g_L)``, ``conj(g_L)[m] = e^{j pi m k_x}``) and
    ``f (N, Bp)`` (``sqrt(L0/d^iota_bu) sqrt(1/(eta+1))``)."""
    N, M = los.shape[0], los.shape[1]
    for b in range(B):
        for n in range(N):
            dx = targets[n, 0, b] - q_b[0, b]
            dy = targets[n, 1, b] - q_b[1, b]
            dz = targets[n, 2, b] - q_b[2, b]
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            scale = math.sqrt(L0[b] / dist ** iota_bu[b])
            z = _cis(math.pi * (dx / dist))
            h = complex(scale * c_los[b], 0.0)
            for m in range(M):
                los[n, m, b] = h
                h = h * z
            f[n, b] = scale * c_nlos[b]


@_jit
def _step_copies(k0, k1, a_in, M, N, L, p_max, v_max, t_d, area, qr, after_move, prop, weights, neg_penalty,
                 gain_floor, e_min, e_max, normals, slot, Lx, Ly, q_b, ev_q, targets, expo, L0, sqrt_L0, ev_theta,
                 ev_W, ev_power, nlos, los, f, noise, out):
    """`mdp_step` for copies k0..k1-1."""
    T = targets.shape[0]
    mn = M * N
    ph = np.empty(2 * T + 1)
    Z = np.empty((max(Lx, Ly, M, 2), 2 * T + 1), dtype=np.complex128)
    R = np.empty((T, M), dtype=np.complex128)
    V = np.empty(Lx * Ly, dtype=np.complex128)
    for k in range(k0, k1):
        # The slot's NLoS parts g_N = (x + j y) / sqrt(2) (as `physics.draw_nlos`).
        for n in range(N):
            for m in range(M):
                nlos[n, m, k] = complex(normals[k, slot, n, m, 0] * _SQRT_HALF,
                                        normals[k, slot, n, m, 1] * _SQRT_HALF)
        # Decoding: clipped entries; W_raw and ||W_raw||_F^2; theta; v and yaw.
        n2 = 0.0
        for m in range(M):
            for i in range(N):
                re = min(max(a_in[k, m * N + i], -1.0), 1.0)
                im = min(max(a_in[k, mn + m * N + i], -1.0), 1.0)
                ev_W[m, i, k] = complex(re, im)
                n2 += re * re + im * im
        if n2 == 0.0:  # a W_raw of zeros has no direction: equal power everywhere
            for m in range(M):
                for i in range(N):
                    ev_W[m, i, k] = 1.0
            n2 = float(mn)
        ev_power[k] = p_max[k] / n2
        for l in range(L):
            ev_theta[l, k] = (min(max(a_in[k, 2 * mn + l], -1.0), 1.0) + 1.0) * math.pi
        v = 0.5 * (min(max(a_in[k, 2 * mn + L], -1.0), 1.0) + 1.0) * v_max[k]
        yaw = math.pi * min(max(a_in[k, 2 * mn + L + 1], -1.0), 1.0)
        # Eq. 15, clipped to the area; the scored position.
        cx, cy, violation = _move(qr[0, k], qr[1, k], v, yaw, t_d[k], area[0, k], area[1, k])
        if not after_move[k]:
            ev_q[0, k], ev_q[1, k], ev_q[2, k] = qr[0, k], qr[1, k], qr[2, k]
        qr[0, k], qr[1, k] = cx, cy
        if after_move[k]:
            ev_q[0, k], ev_q[1, k], ev_q[2, k] = qr[0, k], qr[1, k], qr[2, k]
        # The slot's scores (Eqs. 10, 14), energy (Eq. 16) and reward (Eq. 24).
        rate, G = _slot(k, Lx, Ly, q_b, ev_q, targets, expo, L0, sqrt_L0, ev_theta, ev_W, ev_power[k], True, nlos,
                        los, f, noise, ph, Z, V, R)
        gain_db = 10.0 * math.log10(max(G, gain_floor[k]))
        v2 = v * v
        power = (prop[0, k] * (prop[3, k] + prop[1, k] * v2 / prop[2, k])
                 + prop[5, k] * math.sqrt(math.sqrt(prop[3, k] + v2 * v2 / prop[4, k]) - v2 / prop[6, k])
                 + prop[7, k] * v2 * v)
        energy = power * t_d[k]
        energy_n = (e_max[k] - energy) / (e_max[k] - e_min[k])
        t0 = weights[k, 0] * rate
        t1 = weights[k, 1] * gain_db
        t2 = weights[k, 2] * energy_n
        t3 = neg_penalty[k] * violation
        out[k, 0], out[k, 1], out[k, 2] = rate, gain_db, energy_n
        out[k, 3], out[k, 4], out[k, 5], out[k, 6] = t0, t1, t2, t3
        out[k, 7] = ((t0 + t1) + t2) + t3
        out[k, 8], out[k, 9], out[k, 10], out[k, 11], out[k, 12] = G, energy, v, yaw, violation



@_jit
def mdp_step(a_in, M, N, L, p_max, v_max, t_d, area, qr, after_move, prop, weights, neg_penalty, gain_floor,
             e_min, e_max, normals, slot, Lx, Ly, q_b, ev_q, targets, expo, L0, sqrt_L0, ev_theta, ev_W, ev_power,
             nlos, los, f, noise, out):
    """One MDP slot of K copies (`mdp.BatchMDP.step`), the users' random walk already done.

    Per copy k: g_N from ``normals[k, slot] (N, M, 2)`` into ``nlos``; clip ``a_in[k]`` to [-1, 1];
    decode it (`mdp.decode_action`: W_raw into ``ev_W`` with its full-power scale P_max / ||W_raw||_F^2
    into ``ev_power``, theta = pi (a + 1) into ``ev_theta``, v = (a + 1) V_max / 2, yaw = pi a); move the
    UAV (Eq. 15, `_move`) in ``qr (3, K)``, clipped to ``area (2, K)``; score the slot at the UAV after
    the move (``after_move[k]``) or before it (the position into ``ev_q``); P(v) from ``prop (8, K)``
    (`physics._propulsion_constants`), E = P(v) t_d (Eq. 16), E' = (E_max - E)/(E_max - E_min); the
    reward (Eq. 24) ``sum_i weights_i v_i + neg_penalty * violation`` with v = (R^U, 10 log10 max(G,
    floor), E'). The other arrays are the `physics.SlotEvaluator`'s (`SlotEvaluator.args`).

    ``out (K, 13)`` float64 receives per copy: the vector reward (R^U, G in dB, E'), the reward terms
    (zeta_i eta_i v_i, then neg_penalty * violation), the reward, G, E, v, yaw and the violation (0 or 1).
    """
    _step_copies(0, a_in.shape[0], a_in, M, N, L, p_max, v_max, t_d, area, qr, after_move, prop, weights,
                 neg_penalty, gain_floor, e_min, e_max, normals, slot, Lx, Ly, q_b, ev_q, targets, expo, L0, sqrt_L0,
                 ev_theta, ev_W, ev_power, nlos, los, f, noise, out)

