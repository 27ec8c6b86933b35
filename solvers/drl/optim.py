"""Adam for parameters with a leading agent dimension, with one learning rate per agent.

`torch.optim.Adam` takes one scalar learning rate; training K agents with K learning rates (the
Fig. 4(a) sweep) as one computation needs a rate per leading index. Adam is element-wise, so each
agent's update is exactly what it would be alone (Kingma & Ba 2015, Algorithm 1).

The step runs as torch's fused Adam kernel (``torch._fused_adam_``, one call for all the parameters
of a learning-rate group) where the device has one (CPU, CUDA): agents that share a learning rate
(all of them, unless a sweep gives them different ones) are one group and one call on the whole
tensors; the agents of each other rate are one call on their slices. Elsewhere it is a few
multi-tensor (foreach) kernels. Both compute the same update (to floating-point rounding):
    m = b1 m + (1 - b1) g,  v = b2 v + (1 - b2) g^2,  p -= lr_k / (1 - b1^t) m / (sqrt(v) / sqrt(1 - b2^t) + eps).
The optimiser's state (``state_dict``) is the same either way.
"""

from __future__ import annotations

from typing import Iterable, Sequence

import torch
from torch import Tensor

__all__ = ["BatchedAdam", "step_together"]

_FUSED_DEVICES = ("cpu", "cuda")


class BatchedAdam:
    def __init__(self, params: Iterable[torch.nn.Parameter], lr: Sequence[float] | Tensor,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8, fused: bool | None = None):
        self.params = [p for p in params]
        dev, dt = self.params[0].device, self.params[0].dtype
        self.lr = torch.as_tensor(lr, dtype=dt, device=dev)
        self.b1, self.b2 = betas
        self.eps = eps
        self.t = 0
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]
        if fused is None:
            fused = hasattr(torch, "_fused_adam_") and dev.type in _FUSED_DEVICES
        self.fused = bool(fused)
        # The fused kernel reads the step count from a tensor (it does not increment it); float64 on the CPU.
        self._step_t = torch.zeros((), dtype=torch.float64 if dev.type == "cpu" else torch.float32, device=dev)
        self._set_groups()

    def _set_groups(self) -> None:
        """The agents of each distinct learning rate: [(lr, agent indices)], in order of first agent."""
        groups: dict[float, list[int]] = {}
        for k, r in enumerate(self.lr.reshape(-1).tolist()):
            groups.setdefault(float(r), []).append(k)
        self._groups = list(groups.items())

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        """One Adam step on every parameter with a gradient."""
        self.t += 1
        live = [i for i, p in enumerate(self.params) if p.grad is not None]
        if not live:
            return
        ps = [self.params[i] for i in live]
        gs = [p.grad for p in ps]
        ms = [self.m[i] for i in live]
        vs = [self.v[i] for i in live]
        if self.fused:
            # Without a fused kernel for this device or dtype the call fails in its checks, before it
            # writes anything: the foreach step takes over, for good.
            try:
                self._fused_step(ps, gs, ms, vs)
                return
            except (RuntimeError, NotImplementedError):
                self.fused = False
        self._foreach_step(ps, gs, ms, vs)

    def _fused_step(self, ps, gs, ms, vs) -> None:
        self._step_t.fill_(self.t)
        kw = dict(beta1=self.b1, beta2=self.b2, weight_decay=0.0, eps=self.eps, amsgrad=False, maximize=False)
        if len(self._groups) == 1:  # one learning rate: the whole (K, ...) tensors in one call
            torch._fused_adam_(ps, gs, ms, vs, [], [self._step_t] * len(ps), lr=self._groups[0][0], **kw)
            return
        for lr, ks in self._groups:  # one call per learning rate, on its agents' slices
            sl = lambda xs: [x[k] for x in xs for k in ks]  # noqa: E731
            psk = sl(ps)
            torch._fused_adam_(psk, sl(gs), sl(ms), sl(vs), [], [self._step_t] * len(psk), lr=lr, **kw)

    def _foreach_step(self, ps, gs, ms, vs) -> None:
        c1 = 1 - self.b1 ** self.t
        c2 = 1 - self.b2 ** self.t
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
        self._set_groups()


def step_together(loss: Tensor, grad: Tensor, *opts: BatchedAdam) -> None:
    """One backward pass of `loss` (K,) with ``grad`` (d sum_k L_k / d L_k), then a step of every
    optimiser: the joint step of losses whose parameters do not overlap (``HParams.joint_step``)."""
    for opt in opts:
        opt.zero_grad()
    loss.backward(grad)
    for opt in opts:
        opt.step()
