"""Compiled loops (numba) behind `physics.SlotEvaluator` and `mdp.BatchMDP.step`: one slot of a block of
copies at a time, the copies in the innermost loops (vectorised across copies), every copy through the
same operations in the same order, so a copy's numbers depend on its own inputs only, bit for bit,
whatever the batch.

Arrays are batch last, as the evaluator holds them (``(..., Bp)``, copy ``b`` in the last index).
Nothing here knows a scenario, a solver or the MDP's state: arrays in, arrays out. The equations are
those of `physics` (Eqs. 1-14, 16) and `mdp` (Eqs. 15, 24); `physics.SlotEvaluator` explains the
factorisation of the IRS path that `_slots` uses (H_br is rank one, so the IRS sums are UPA sums).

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


_TAB_F = _TAB.view(np.float64).copy()  # cos, sin of entry i at 2i, 2i + 1 (one cache line)
_NB = 64  # copies per block of `_slots` (its scratch stays in the L1/L2 cache)


@_jit
def _cis(x):
    """exp(j x) by the table above, for finite x with |x| < 2^52 / NT (NaN gives NaN): (cos x, sin x)."""
    u = x * _TURN
    m = np.rint(u)
    r = u - m
    z = r * r
    i = 2 * (np.int64(m) & (_NT - 1))
    er, ei = _TAB_F[i], _TAB_F[i + 1]
    cr, ci = z * _C1 + 1.0, (z * _S2 + _H) * r
    return er * cr - ei * ci, er * ci + ei * cr


@_jit
def _scratch(T, M, L, Lm, nb):
    """`_slots`' work arrays for blocks of at most ``nb`` copies (allocated once per batch)."""
    P = 2 * T + 1
    return (np.empty((P, nb)), np.empty((Lm, P, nb)), np.empty((Lm, P, nb)), np.empty((L, nb)), np.empty((L, nb)),
            np.empty((T, M, nb)), np.empty((T, M, nb)), np.empty((T + 1, nb)), np.empty((T + 1, nb)),
            np.empty(nb), np.empty(nb), np.empty(nb), np.empty(nb), np.empty(nb), np.empty(nb))


@_jit
def _blocks(B, Lx, Ly, q_b, q_r, targets, expo, L0, sqrt_L0, theta, W, w_power, use_w_power, use_nlos, g, g_scale,
            los, f, noise, rate_out, G_out):
    """`_slots` over copies 0..B-1 in blocks of `_NB`, with one set of work arrays."""
    Lm = max(Lx, Ly, W.shape[0], 2)
    work = _scratch(targets.shape[0], W.shape[0], Lx * Ly, Lm, min(_NB, max(B, 1)))
    for b0 in range(0, B, _NB):
        _slots(b0, min(_NB, B - b0), Lx, Ly, q_b, q_r, targets, expo, L0, sqrt_L0, theta, W, w_power, use_w_power,
               use_nlos, g, g_scale, los, f, noise, rate_out, G_out, work)


@_jit
def _slots(b0, nb, Lx, Ly, q_b, q_r, targets, expo, L0, sqrt_L0, theta, W, w_power, use_w_power, use_nlos, g,
           g_scale, los, f, noise, rate_out, G_out, work):
    """(R^U, G) of copies b0..b0+nb-1 (`physics.SlotEvaluator`, whose inputs these are) into ``rate_out`` and
    ``G_out`` at the same indices; ``w_power[b]`` scales W's power when ``use_w_power``; the NLoS parts
    g_N of copy b are ``g_scale * (g[b, n, 2m] + j g[b, n, 2m + 1])`` (``g (B, N, 2M)`` float64: the
    evaluator's complex ``nlos`` viewed as floats with scale 1, or the step's normals with 1/sqrt(2)).

    Every loop runs over the copies innermost (the arrays are batch last; unsigned indices, complex
    arrays read through float views, so the compiler vectorises across copies), and each copy goes
    through the same floating-point operations in the same order: complex a * b = (a.re b.re - a.im b.im,
    a.re b.im + a.im b.re), a real x taken as x + 0j, sums from 0. A copy's numbers therefore do not
    depend on the batch or the block. ``work``: the arrays of `_scratch` (at least nb copies wide)."""
    T = targets.shape[0]
    N = T - 1
    M = W.shape[0]
    L = Lx * Ly
    P = 2 * T + 1
    Lm = max(Lx, Ly, M, 2)
    u0 = np.uint64(b0)
    J = np.uint64(nb)
    one = np.uint64(1)
    Wf, losf = W.view(np.float64), los.view(np.float64)  # re at 2b, im at 2b + 1
    ph, Zr, Zi, Vr, Vi, Rr, Ri, d2, amp, Sr, Si, ar, ai, yr, yi = work
    # Geometry: BS -> IRS (row T of d2, ph[2T] = pi k_x), then IRS -> user t / target; pi k_x, pi k_y of
    # each (Eqs. 2, 4, 14); Sr, Si hold pi k_x, pi k_y of the BS -> IRS direction.
    for j in range(J):
        b = u0 + j
        dx0 = q_r[0, b] - q_b[0, b]
        dy0 = q_r[1, b] - q_b[1, b]
        dz0 = q_r[2, b] - q_b[2, b]
        d2_0 = dx0 * dx0 + dy0 * dy0 + dz0 * dz0
        ip0 = math.pi / math.sqrt(d2_0)
        Sr[j], Si[j] = dx0 * ip0, dy0 * ip0
        d2[T, j] = d2_0
        ph[2 * T, j] = dx0 * ip0
    for t in range(T):
        for j in range(J):
            b = u0 + j
            dx = targets[t, 0, b] - q_r[0, b]
            dy = targets[t, 1, b] - q_r[1, b]
            dz = targets[t, 2, b] - q_r[2, b]
            d = dx * dx + dy * dy + dz * dz
            ip = math.pi / math.sqrt(d)
            ph[2 * t, j] = dx * ip + Sr[j]
            ph[2 * t + 1, j] = dy * ip + Si[j]
            d2[t, j] = d
    # Amplitudes: d_br^(-iota_br/2) into amp[T], d_ru_t^(-iota_ru/2) into amp[t].
    for j in range(J):
        amp[T, j] = d2[T, j] ** expo[0, u0 + j]
    for t in range(N):
        for j in range(J):
            amp[t, j] = d2[t, j] ** expo[1 + t, u0 + j]
    # Powers z^0..z^(Lm-1) of the 2T + 1 phasors: the UPA's x and y steps for each t, conj(alpha_b).
    for p in range(P):
        for j in range(J):
            zr, zi = _cis(ph[p, j])
            Zr[0, p, j], Zi[0, p, j] = 1.0, 0.0
            Zr[1, p, j], Zi[1, p, j] = zr, zi
        for m in range(2, Lm):
            for j in range(J):
                a, c = Zr[m - 1, p, j], Zi[m - 1, p, j]
                zr, zi = Zr[1, p, j], Zi[1, p, j]
                Zr[m, p, j] = a * zr - c * zi
                Zi[m, p, j] = a * zi + c * zr
    for l in range(L):
        for j in range(J):
            Vr[l, j], Vi[l, j] = _cis(theta[l, u0 + j])  # e^{j theta_l}
    # S_t = sum_ly zy_t^ly sum_lx zx_t^lx e^{j theta[lx Ly + ly]} (Eqs. 7, 14), each sum from 0j.
    for t in range(T):
        for j in range(J):
            Sr[j], Si[j] = 0.0, 0.0
        for ly in range(Ly):
            for j in range(J):
                ar[j], ai[j] = 0.0, 0.0
            for lx in range(Lx):
                l = lx * Ly + ly
                for j in range(J):
                    zr, zi, vr, vi = Zr[lx, 2 * t, j], Zi[lx, 2 * t, j], Vr[l, j], Vi[l, j]
                    ar[j] = ar[j] + (zr * vr - zi * vi)
                    ai[j] = ai[j] + (zr * vi + zi * vr)
            for j in range(J):
                zr, zi = Zr[ly, 2 * t + 1, j], Zi[ly, 2 * t + 1, j]
                Sr[j] = Sr[j] + (ar[j] * zr - ai[j] * zi)
                Si[j] = Si[j] + (ar[j] * zi + ai[j] * zr)
        if t < N:
            # h~_t = conj(h_bu) + aS conj(alpha_b) with aS = S_t (s_t sqrt(beta_br)) (Eq. 7);
            # conj(h_bu) = los + conj(g_N) f (Eq. 1).
            for j in range(J):
                x = amp[t, j] * (L0[u0 + j] * amp[T, j])
                ar[j] = Sr[j] * x - Si[j] * 0.0
                ai[j] = Sr[j] * 0.0 + Si[j] * x
            for m in range(M):
                for j in range(J):
                    k = np.uint64(2) * (u0 + j)
                    hr, hi = losf[t, m, k], losf[t, m, k + one]
                    if use_nlos:
                        b = u0 + j
                        gr, gi, fb = g[b, t, 2 * m] * g_scale, -(g[b, t, 2 * m + 1] * g_scale), f[t, b]
                        hr = hr + (gr * fb - gi * 0.0)
                        hi = hi + (gr * 0.0 + gi * fb)
                    zr, zi = Zr[m, 2 * T, j], Zi[m, 2 * T, j]
                    Rr[t, m, j] = hr + (ar[j] * zr - ai[j] * zi)
                    Ri[t, m, j] = hi + (ar[j] * zi + ai[j] * zr)
        else:
            # b^H Phi H_br = sqrt(beta_br) S_g conj(alpha_b) (Eq. 14).
            for j in range(J):
                sb = sqrt_L0[u0 + j] * amp[T, j]
                ar[j] = Sr[j] * sb - Si[j] * 0.0
                ai[j] = Sr[j] * 0.0 + Si[j] * sb
            for m in range(M):
                for j in range(J):
                    zr, zi = Zr[m, 2 * T, j], Zi[m, 2 * T, j]
                    Rr[t, m, j] = zr * ar[j] - zi * ai[j]
                    Ri[t, m, j] = zr * ai[j] + zi * ar[j]
    # |h~_n w_i|^2 and |b^H Phi H_br w_i|^2; SINR (Eq. 11), R^U (Eq. 10), G (Eq. 14). Sr: the sum of
    # powers, Si: the signal's, ar: R^U, ai: G.
    for j in range(J):
        ar[j] = 0.0
    for n in range(T):
        for j in range(J):
            Sr[j], Si[j] = 0.0, 0.0
        for i in range(N):
            for j in range(J):
                yr[j], yi[j] = 0.0, 0.0
            for m in range(M):
                for j in range(J):
                    k = np.uint64(2) * (u0 + j)
                    wr, wi = Wf[m, i, k], Wf[m, i, k + one]
                    hr, hi = Rr[n, m, j], Ri[n, m, j]
                    yr[j] = yr[j] + (hr * wr - hi * wi)
                    yi[j] = yi[j] + (hr * wi + hi * wr)
            for j in range(J):
                p = (yr[j] * yr[j] + yi[j] * yi[j]) * (w_power[u0 + j] if use_w_power else 1.0)
                Sr[j] = Sr[j] + p
                if i == n:
                    Si[j] = p
        if n < N:
            for j in range(J):
                yr[j] = Si[j] / (Sr[j] - Si[j] + noise[u0 + j]) + 1.0
            for j in range(J):
                ar[j] = ar[j] + math.log2(yr[j])
    for j in range(J):
        rate_out[u0 + j] = ar[j]
        G_out[u0 + j] = Sr[j]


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
    """``(R^U (B,), G (B,))`` float64 of copies 0..B-1 (`physics.SlotEvaluator.__call__`), in blocks of
    `_NB` copies (`_slots`)."""
    rate, G = np.empty(B), np.empty(B)
    g = nlos.view(np.float64)  # (B, N, 2M)
    _blocks(B, Lx, Ly, q_b, q_r, targets, expo, L0, sqrt_L0, theta, W, w_power, use_w_power, use_nlos, g, 1.0,
            los, f, noise, rate, G)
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
            zr, zi = _cis(math.pi * (dx / dist))
            z = complex(zr, zi)
            h = complex(scale * c_los[b], 0.0)
            for m in range(M):
                los[n, m, b] = h
                h = h * z
            f[n, b] = scale * c_nlos[b]


@_jit
def mdp_step(a_in, M, N, L, p_max, v_max, t_d, area, qr, after_move, prop, weights, neg_penalty, gain_floor,
             e_min, e_max, normals, slot, Lx, Ly, q_b, ev_q, targets, expo, L0, sqrt_L0, ev_theta, ev_W, ev_power,
             los, f, noise, out):
    """One MDP slot of K copies (`mdp.BatchMDP.step`), the users' random walk already done.

    Per copy k: g_N = (x + j y) / sqrt(2) from ``normals[k, slot] (N, M, 2)`` (``normals (K, block, N, M,
    2)`` C-contiguous, each copy's block of slots as its generator drew it; as `physics.draw_nlos`);
    clip ``a_in[k]`` to [-1, 1]; decode it (`mdp.decode_action`: W_raw into ``ev_W`` with its full-power
    scale P_max / ||W_raw||_F^2 into ``ev_power``, theta = pi (a + 1) into ``ev_theta``, v = (a + 1) V_max / 2, yaw = pi a); move the
    UAV (Eq. 15, `_move`) in ``qr (3, K)``, clipped to ``area (2, K)``; score the slot at the UAV after
    the move (``after_move[k]``) or before it (the position into ``ev_q``); P(v) from ``prop (8, K)``
    (`physics._propulsion_constants`), E = P(v) t_d (Eq. 16), E' = (E_max - E)/(E_max - E_min); the
    reward (Eq. 24) ``sum_i weights_i v_i + neg_penalty * violation`` with v = (R^U, 10 log10 max(G,
    floor), E'). The other arrays are the `physics.SlotEvaluator`'s (`SlotEvaluator.args`).

    ``out (K, 13)`` float64 receives per copy: the vector reward (R^U, G in dB, E'), the reward terms
    (zeta_i eta_i v_i, then neg_penalty * violation), the reward, G, E, v, yaw and the violation (0 or 1).
    """
    K = a_in.shape[0]
    mn = M * N
    # Loops over the copies innermost where they write batch-last arrays (a copy's operations, and
    # their order, are those of one copy alone).
    # Decoding: clipped entries; W_raw and ||W_raw||_F^2 (summed over m, then i); theta; v and yaw.
    n2 = np.zeros(K)
    Wf = ev_W.view(np.float64)  # re of copy k at 2k, im at 2k + 1
    KK, two = np.uint64(K), np.uint64(2)  # unsigned copy indices: contiguous, vectorised stores
    for m in range(M):
        for i in range(N):
            e = m * N + i
            for k in range(KK):
                re = min(max(a_in[k, e], -1.0), 1.0)
                im = min(max(a_in[k, mn + e], -1.0), 1.0)
                Wf[m, i, two * k] = re
                Wf[m, i, two * k + np.uint64(1)] = im
                n2[k] += re * re + im * im
    for k in range(K):
        if n2[k] == 0.0:  # a W_raw of zeros has no direction: equal power everywhere
            for m in range(M):
                for i in range(N):
                    ev_W[m, i, k] = 1.0
            n2[k] = float(mn)
        ev_power[k] = p_max[k] / n2[k]
    for l in range(L):
        for k in range(KK):
            ev_theta[l, k] = (min(max(a_in[k, 2 * mn + l], -1.0), 1.0) + 1.0) * math.pi
    for k in range(K):
        v = 0.5 * (min(max(a_in[k, 2 * mn + L], -1.0), 1.0) + 1.0) * v_max[k]
        yaw = math.pi * min(max(a_in[k, 2 * mn + L + 1], -1.0), 1.0)
        # Eq. 15, clipped to the area; the scored position.
        cx, cy, violation = _move(qr[0, k], qr[1, k], v, yaw, t_d[k], area[0, k], area[1, k])
        if not after_move[k]:
            ev_q[0, k], ev_q[1, k], ev_q[2, k] = qr[0, k], qr[1, k], qr[2, k]
        qr[0, k], qr[1, k] = cx, cy
        if after_move[k]:
            ev_q[0, k], ev_q[1, k], ev_q[2, k] = qr[0, k], qr[1, k], qr[2, k]
        out[k, 10], out[k, 11], out[k, 12] = v, yaw, violation
    # The slot's scores (Eqs. 10, 14), in blocks of copies (`_slots`).
    rate_k, G_k = np.empty(K), np.empty(K)
    g = normals.reshape((K, normals.shape[1], N, 2 * M))[:, slot]  # (K, N, 2M), strided over k
    _blocks(K, Lx, Ly, q_b, ev_q, targets, expo, L0, sqrt_L0, ev_theta, ev_W, ev_power, True, True, g, _SQRT_HALF,
            los, f, noise, rate_k, G_k)
    # Energy (Eq. 16) and reward (Eq. 24).
    for k in range(K):
        rate, G, v, violation = rate_k[k], G_k[k], out[k, 10], out[k, 12]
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
        out[k, 8], out[k, 9] = G, energy
