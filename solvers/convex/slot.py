"""One slot's data for the per-slot solvers, and the slot objective they share.

A `Slot` holds one slot's channels (docs/model.md, Eqs. 1-7, 14) plus sigma^2 and P_max. Everything the
solvers need is computed by `moisac.physics`; this module only packages it:

* composite rows ``h~_n = h_bu_n^H + h_ru_n^H Phi H_br`` (`physics.composite_channel`),
* ``R^U`` (`physics.sum_rate`), ``G`` (`physics.beampattern_gain`), SINR (`physics.sinr`),
* the zeta-weighted slot objective ``f = zeta1 eta1 R^U + zeta2 eta2 10 log10 max(G, floor)``
  (Eq. 24 without the energy term, which does not depend on W or theta).

Linear parametrisations in theta used by the IRS step: with ``v = exp(j theta)``,

* ``h~_n w_i = d_ni + sum_l v_l a_nil``, ``d_ni = h_bu_n^H w_i``, ``a_nil = conj(h_ru_nl) (H_br w_i)_l``,
* ``b^H Phi H_br w_n = sum_l v_l c_nl``, ``c_nl = conj(b_l) (H_br w_n)_l``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from moisac import physics
from moisac.scenario import Scenario

__all__ = ["Slot", "SlotWeights", "slot_from_scenario", "full_power", "power"]


@dataclass(frozen=True)
class SlotWeights:
    """``(zeta1 eta1, zeta2 eta2)`` of Eq. 24 and the gain floor of G' (linear)."""

    rate: float = 1.0
    gain_db: float = 0.1
    gain_floor: float = 1e-15

    @classmethod
    def of(cls, scenario: Scenario) -> "SlotWeights":
        z, e = scenario.reward.zeta, scenario.reward.eta
        return cls(z[0] * e[0], z[1] * e[1], 10 ** (scenario.reward.gain_floor_db / 10))

    def value(self, rate: np.ndarray, gain: np.ndarray) -> np.ndarray:
        """f = w_R R^U + w_G 10 log10 max(G, floor)."""
        return self.rate * np.asarray(rate) + self.gain_db * 10 * np.log10(np.maximum(gain, self.gain_floor))


@dataclass(frozen=True)
class Slot:
    """One slot's channels (leading batch dimensions allowed for the batched closed forms)."""

    H_br: np.ndarray  # (..., L, M)
    h_ru: np.ndarray  # (..., N, L)
    h_bu: np.ndarray  # (..., N, M)
    b: np.ndarray  # (..., L)
    alpha_br: np.ndarray  # (..., L)
    alpha_b: np.ndarray  # (..., M)
    beta_br: np.ndarray  # (...)
    noise: float  # sigma^2, W
    p_max: float  # W

    @classmethod
    def of(cls, ch: physics.Channels, noise: float, p_max: float) -> "Slot":
        return cls(*ch, noise=float(noise), p_max=float(p_max))

    @property
    def M(self) -> int:
        return self.H_br.shape[-1]

    @property
    def N(self) -> int:
        return self.h_bu.shape[-2]

    @property
    def L(self) -> int:
        return self.H_br.shape[-2]

    def __getitem__(self, idx) -> "Slot":
        """One slot (or a sub-batch) of a batched Slot."""
        return Slot(self.H_br[idx], self.h_ru[idx], self.h_bu[idx], self.b[idx], self.alpha_br[idx],
                    self.alpha_b[idx], self.beta_br[idx], self.noise, self.p_max)

    # -- objectives (all via moisac.physics) ---------------------------------------------------
    def H(self, theta: np.ndarray) -> np.ndarray:
        """Composite rows (..., N, M) for phases theta (Eq. 7)."""
        return physics.composite_channel(self.h_bu, self.h_ru, theta, self.H_br)

    def rate(self, W: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return physics.sum_rate(self.H(theta), W, self.noise)

    def sinr(self, W: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return physics.sinr(self.H(theta), W, self.noise)

    def gain(self, W: np.ndarray, theta: np.ndarray) -> np.ndarray:
        return physics.beampattern_gain(self.b, theta, self.H_br, W)

    def sensing_row(self, theta: np.ndarray) -> np.ndarray:
        """``c = b^H Phi H_br`` (..., M): G = sum_n |c w_n|^2."""
        v = np.exp(1j * np.asarray(theta, dtype=float))
        return ((self.b.conj() * v)[..., None, :] @ self.H_br)[..., 0, :]

    # -- linear forms in v = exp(j theta) (module docstring) ------------------------------------
    def irs_terms(self, W: np.ndarray):
        """(d (..., N, N), a (..., N, N, L), c (..., N, L)) with d[n, i] = h_bu_n^H w_i,
        a[n, i, l] = conj(h_ru_nl) (H_br w_i)_l, c[n, l] = conj(b_l) (H_br w_n)_l."""
        HW = self.H_br @ W  # (..., L, N): column i = H_br w_i
        d = self.h_bu.conj() @ W  # (..., N, N)
        a = self.h_ru.conj()[..., :, None, :] * np.swapaxes(HW, -1, -2)[..., None, :, :]
        c = self.b.conj()[..., None, :] * np.swapaxes(HW, -1, -2)
        return d, a, c


def slot_from_scenario(scenario: Scenario, q_r: np.ndarray, *, nlos: np.ndarray | None = None,
                       q_u: np.ndarray | None = None, q_g: np.ndarray | None = None) -> Slot:
    """The slot at UAV position(s) q_r (..., 3): full channel with `nlos`, LoS mean without."""
    ch = physics.channels(scenario, np.asarray(q_r, float), None, q_u=q_u, q_g=q_g, nlos=nlos)
    return Slot.of(ch, scenario.channel.noise_power, scenario.bs.p_max)


def power(W: np.ndarray) -> np.ndarray:
    """sum_n ||w_n||^2 (...)."""
    W = np.asarray(W)
    return (W.real ** 2 + W.imag ** 2).sum(axis=(-2, -1))


def full_power(W: np.ndarray, p_max: float) -> np.ndarray:
    """W scaled to sum_n ||w_n||^2 = P_max. Scaling up raises every SINR and G, so this never hurts."""
    p = power(W)
    return W * np.sqrt(p_max / np.where(p > 0, p, 1.0))[..., None, None]
