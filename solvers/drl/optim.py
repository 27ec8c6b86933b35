"""Adam for parameters with a leading agent dimension, with one learning rate per agent.

`torch.optim.Adam` takes one scalar learning rate; training K agents with K learning rates (the
Fig. 4(a) sweep) as one computation needs a rate per leading index. Adam is element-wise, so each
agent's update is exactly what it would be alone (Kingma & Ba 2015, Algorithm 1).
"""

from __future__ import annotations

from typing import Iterable, Sequence

import torch
from torch import Tensor

__all__ = ["BatchedAdam"]


class BatchedAdam:
    def __init__(self, params: Iterable[torch.nn.Parameter], lr: Sequence[float] | Tensor,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8):
        self.params = [p for p in params]
        dev, dt = self.params[0].device, self.params[0].dtype
        self.lr = torch.as_tensor(lr, dtype=dt, device=dev)
        self.b1, self.b2 = betas
        self.eps = eps
        self.t = 0
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        """One Adam step on every parameter with a gradient, as a few multi-tensor (foreach) kernels."""
        self.t += 1
        c1 = 1 - self.b1 ** self.t
        c2 = 1 - self.b2 ** self.t
        live = [i for i, p in enumerate(self.params) if p.grad is not None]
        ps = [self.params[i] for i in live]
        gs = [p.grad for p in ps]
        ms = [self.m[i] for i in live]
        vs = [self.v[i] for i in live]
        torch._foreach_lerp_(ms, gs, 1 - self.b1)  # m_t = b1 m + (1 - b1) g
        torch._foreach_mul_(vs, self.b2)
        torch._foreach_addcmul_(vs, gs, gs, value=1 - self.b2)  # v_t = b2 v + (1 - b2) g^2
        denom = torch._foreach_div(vs, c2)
        torch._foreach_sqrt_(denom)
        torch._foreach_add_(denom, self.eps)  # sqrt(v_hat) + eps
        upd = torch._foreach_div(ms, denom)
        for p, u in zip(ps, upd):  # p -= lr_k m_hat / (sqrt(v_hat) + eps), lr_k per agent
            p.sub_(u.mul_(self.lr.view((-1,) + (1,) * (p.dim() - 1)) / c1))

    def state_dict(self) -> dict:
        return {"t": self.t, "m": [x.clone() for x in self.m], "v": [x.clone() for x in self.v], "lr": self.lr.clone()}

    def load_state_dict(self, d: dict) -> None:
        self.t = int(d["t"])
        for dst, src in zip(self.m, d["m"]):
            dst.copy_(src)
        for dst, src in zip(self.v, d["v"]):
            dst.copy_(src)
        self.lr = d["lr"].to(self.lr.device)
