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
        self.t += 1
        c1 = 1 - self.b1 ** self.t
        c2 = 1 - self.b2 ** self.t
        for p, m, v in zip(self.params, self.m, self.v):
            if p.grad is None:
                continue
            g = p.grad
            m.mul_(self.b1).add_(g, alpha=1 - self.b1)  # m_t = b1 m + (1 - b1) g
            v.mul_(self.b2).addcmul_(g, g, value=1 - self.b2)  # v_t = b2 v + (1 - b2) g^2
            denom = (v / c2).sqrt_().add_(self.eps)
            step = self.lr.view((-1,) + (1,) * (p.dim() - 1)) / c1
            p.addcdiv_(m * step, denom, value=-1.0)  # p -= lr m_hat / (sqrt(v_hat) + eps)

    def state_dict(self) -> dict:
        return {"t": self.t, "m": [x.clone() for x in self.m], "v": [x.clone() for x in self.v], "lr": self.lr.clone()}

    def load_state_dict(self, d: dict) -> None:
        self.t = int(d["t"])
        for dst, src in zip(self.m, d["m"]):
            dst.copy_(src)
        for dst, src in zip(self.v, d["v"]):
            dst.copy_(src)
        self.lr = d["lr"].to(self.lr.device)
