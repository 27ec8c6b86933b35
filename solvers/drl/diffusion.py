"""The diffusion actor's noise schedules and reverse chain (Eqs. 31-41, docs/model.md).

Reverse step, from x_G ~ N(0, I) down to x_0 (the action):
    x_{g-1} = (x_g - beta_g / sqrt(1 - abar_g) * tanh(eps_eta(x_g, g, s))) / sqrt(alpha_g) + sqrt(beta~_g) z,
    beta~_g = beta_g (1 - abar_{g-1}) / (1 - abar_g),  abar_0 = 1  (so beta~_1 = 0: no noise at the last step),
then x_0 is clipped to [-1, 1]. The paper's (beta~_g)^2 in Eq. 41 and abar_{-1} in Eq. 36 are typos.
The chain is reparameterised (all noise is an input), so -Q(s, actor(s)) trains through all G steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

__all__ = ["betas", "Schedule", "StackedSchedule", "reverse_chain", "reverse_chain_raw"]


def betas(kind: str, G: int, *, c1: float = 0.1, c2: float = 10.0, linear_start: float = 1e-4,
          linear_end: float = 2e-2, cosine_s: float = 0.008) -> Tensor:
    """beta_1..beta_G (float64) of the VP (Eq. 32), linear or cosine schedule."""
    g = torch.arange(1, G + 1, dtype=torch.float64)
    if kind == "vp":
        return 1.0 - torch.exp(-c1 / G - (2 * g - 1) / (2 * G ** 2) * (c2 - c1))
    if kind == "linear":
        return torch.linspace(linear_start, linear_end, G, dtype=torch.float64)
    if kind == "cosine":
        f = lambda t: torch.cos((t / G + cosine_s) / (1 + cosine_s) * math.pi / 2) ** 2  # noqa: E731
        abar = f(torch.arange(0, G + 1, dtype=torch.float64)) / f(torch.tensor(0.0, dtype=torch.float64))
        return torch.clamp(1 - abar[1:] / abar[:-1], max=0.999)
    raise ValueError(f"unknown noise schedule {kind!r}: expected 'vp', 'linear' or 'cosine'")


@dataclass(frozen=True)
class Schedule:
    """alpha_g, abar_g and the posterior variance beta~_g for g = 1..G (index g - 1)."""

    beta: Tensor
    alpha: Tensor
    abar: Tensor
    beta_tilde: Tensor

    @classmethod
    def make(cls, kind: str, G: int, **kw) -> "Schedule":
        beta = betas(kind, G, **kw)
        alpha = 1 - beta
        abar = torch.cumprod(alpha, 0)
        abar_prev = torch.cat([torch.ones(1, dtype=abar.dtype), abar[:-1]])
        sched = cls(beta, alpha, abar, beta * (1 - abar_prev) / (1 - abar))
        # The chain runs at every action and update: its per-step scalars are computed once, as floats.
        object.__setattr__(sched, "_step", [sched._step_coefficients(g) for g in range(1, G + 1)])
        object.__setattr__(sched, "_post", [sched._posterior_coefficients(g) for g in range(1, G + 1)])
        object.__setattr__(sched, "_scales", {})
        return sched

    def noise_scales(self, dtype, device, ndim: int) -> Tensor:
        """sqrt(beta~_g) of the steps g = G..2 that add noise, as a (G - 1, 1, ..., 1) tensor of ``ndim``
        dimensions (to scale ``noise[1:]`` of `reverse_chain` in one multiplication); cached."""
        key = (dtype, torch.device(device), ndim)
        if key not in self._scales:
            vals = [self.step_coefficients(g)[2] for g in range(self.G, 1, -1)]
            self._scales[key] = torch.tensor(vals, dtype=dtype, device=device).view((-1,) + (1,) * (ndim - 1))
        return self._scales[key]

    @property
    def G(self) -> int:
        return len(self.beta)

    def step_coefficients(self, g: int) -> tuple[float, float, float]:
        """(1/sqrt(alpha_g), beta_g/sqrt(1 - abar_g), sqrt(beta~_g)) of step g (1-based)."""
        return self._step[g - 1]

    def posterior_coefficients(self, g: int) -> tuple[float, float, float, float]:
        """Eq. 37's (sqrt(abar_{g-1}) beta_g/(1 - abar_g), sqrt(alpha_g)(1 - abar_{g-1})/(1 - abar_g)) and
        Eq. 38's (sqrt(abar_g), sqrt(1 - abar_g)) of step g (1-based)."""
        return self._post[g - 1]

    def _step_coefficients(self, g: int) -> tuple[float, float, float]:
        i = g - 1
        return (float(1 / torch.sqrt(self.alpha[i])), float(self.beta[i] / torch.sqrt(1 - self.abar[i])),
                float(torch.sqrt(self.beta_tilde[i])))

    def _posterior_coefficients(self, g: int) -> tuple[float, float, float, float]:
        i = g - 1
        abar_prev = self.abar[i - 1] if i > 0 else torch.tensor(1.0, dtype=self.abar.dtype)
        c_x0 = torch.sqrt(abar_prev) * self.beta[i] / (1 - self.abar[i])
        c_xg = torch.sqrt(self.alpha[i]) * (1 - abar_prev) / (1 - self.abar[i])
        return float(c_x0), float(c_xg), float(torch.sqrt(self.abar[i])), float(torch.sqrt(1 - self.abar[i]))


class StackedSchedule:
    """K agents' schedules (one each, all with the same G) as (K, 1, 1) coefficient tensors, so that
    agents with different noise schedules run one batched chain (x is (K, B, A))."""

    def __init__(self, schedules: "list[Schedule]", dtype=torch.float32, device="cpu"):
        Gs = {s.G for s in schedules}
        if len(Gs) != 1:
            raise ValueError(f"stacked schedules need one number of steps G, got {sorted(Gs)}")
        self.G = Gs.pop()
        col = lambda vals: torch.tensor(vals, dtype=dtype, device=device).view(-1, 1, 1)  # noqa: E731
        self._step = [tuple(col(c) for c in zip(*[s.step_coefficients(g) for s in schedules]))
                      for g in range(1, self.G + 1)]
        self._post = [tuple(col(c) for c in zip(*[s.posterior_coefficients(g) for s in schedules]))
                      for g in range(1, self.G + 1)]
        self._scales: dict = {}

    def step_coefficients(self, g: int):
        return self._step[g - 1]

    def posterior_coefficients(self, g: int):
        return self._post[g - 1]

    def noise_scales(self, dtype, device, ndim: int) -> Tensor:
        """sqrt(beta~_g) of the steps g = G..2, (G - 1, K, 1, ..., 1) (see `Schedule.noise_scales`)."""
        key = (dtype, torch.device(device), ndim)
        if key not in self._scales:
            s = torch.stack([self.step_coefficients(g)[2] for g in range(self.G, 1, -1)])  # (G - 1, K, 1, 1)
            s = s.to(dtype=dtype, device=device)
            self._scales[key] = s.view(s.shape[:2] + (1,) * (ndim - 2))
        return self._scales[key]


def reverse_chain(eps: Callable[[Tensor, int], Tensor], schedule: Schedule, noise: Tensor,
                  clip_denoised: bool = False, squash: bool = True, return_raw: bool = False,
                  clip_last: bool = True) -> Tensor:
    """Run the reverse process. ``eps(x_g, g)`` is the denoiser with the state bound in.

    ``noise`` (G, ..., A) holds standard normals: noise[0] is x_G, noise[j] (j = 1..G-1) is z of the
    step g = G - j + 1 (step g = 1 adds none). Returns x_0 clipped to [-1, 1].

    ``clip_denoised=False`` is docs/model.md's mean, Eq. 39. ``True`` computes the same mean the paper's
    way round, Eq. 38 then Eq. 37, but clips the estimate x^_0 to [-1, 1] in between (DDPM practice,
    as Diffusion-QL does): kappa = c0 clip(x^_0) + c1 x_g; without the clip both are one formula.
    ``squash=False`` uses the denoiser's eps as it is, without Eq. 39's tanh. ``return_raw`` returns
    (x_0 clipped, x_0 before the final clip). ``clip_last=False`` leaves the last step's x_0 estimate
    unclipped (with ``clip_denoised`` the last step's output is that estimate, since c_xg = 0 at g = 1),
    for an action head that bounds x_0 itself (`nets.ActionHead` "structured").
    """
    x = reverse_chain_raw(eps, schedule, noise, clip_denoised, squash, clip_last)
    return (x.clamp(-1.0, 1.0), x) if return_raw else x.clamp(-1.0, 1.0)


def reverse_chain_raw(eps: Callable[[Tensor, int], Tensor], schedule: Schedule, noise: Tensor,
                      clip_denoised: bool = False, squash: bool = True, clip_last: bool = True) -> Tensor:
    """`reverse_chain`'s x_0 before the final clip.

    The arithmetic of Eqs. 37-39 and 41 in few tensor operations: each y + a x one fused operation and
    every step's noise term sqrt(beta~_g) z one multiplication for the whole chain. At g = 1 the
    coefficient of x_g in Eq. 37 is 0 (abar_0 = 1), and the term is left out."""
    G = schedule.G
    x = noise[0]
    zs = (noise[1:] * schedule.noise_scales(noise.dtype, noise.device, noise.dim())).unbind(0) if G > 1 else ()
    for j, g in enumerate(range(G, 0, -1)):
        e = eps(x, g)
        if squash:
            e = torch.tanh(e)
        if clip_denoised:
            c_x0, c_xg, sqrt_abar, sqrt_1m_abar = schedule.posterior_coefficients(g)
            x0 = _axpy(x, e, sqrt_1m_abar, -1.0) / sqrt_abar  # Eq. 38
            if g > 1 or clip_last:
                x0 = x0.clamp(-1.0, 1.0)  # clipped
            # Eq. 37 (+ the noise): c_x0 x0 + c_xg x + sqrt(beta~_g) z
            if g > 1:
                x = _axpy(_axpy(zs[j], x, c_xg), x0, c_x0)
            elif isinstance(c_xg, Tensor) or c_xg != 0.0:
                x = _axpy(x * c_xg, x0, c_x0)
            else:
                x = x0 * c_x0
        else:
            inv_sqrt_alpha, c_eps, _ = schedule.step_coefficients(g)
            d = _axpy(x, e, c_eps, -1.0)  # Eq. 39: (x - c_eps e) / sqrt(alpha) (+ the noise)
            x = _axpy(zs[j], d, inv_sqrt_alpha) if g > 1 else d * inv_sqrt_alpha
    return x


def _axpy(y: Tensor, x: Tensor, a, sign: float = 1.0) -> Tensor:
    """y + sign a x, one fused operation: `a` a Python number (`Schedule`) or a tensor (`StackedSchedule`)."""
    if isinstance(a, Tensor):
        return torch.addcmul(y, a, x, value=sign)
    return torch.add(y, x, alpha=sign * a)
