"""Networks batched over K independent agents: every weight has a leading agent dimension.

K agents of one shape run as one batched matmul (`torch.baddbmm`) instead of K small ones; a single
agent is K = 1. Each agent's parameters are initialised from its own `torch.Generator`, in a fixed
order, so agent k is the same network whether it is trained alone or beside others.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import Tensor, nn

__all__ = ["BatchedLinear", "BatchedMLP", "sinusoidal_embedding", "Denoiser", "MLPActor", "Critic", "GaussianActor"]


class BatchedLinear(nn.Module):
    """y = x W + b per agent: x (K, B, in) -> (K, B, out); W (K, in, out), b (K, 1, out).

    Initialised like `torch.nn.Linear`: U(-1/sqrt(in), 1/sqrt(in)) for weights and biases.
    """

    def __init__(self, K: int, n_in: int, n_out: int, generators: Sequence[torch.Generator], dtype=torch.float32):
        super().__init__()
        bound = 1.0 / math.sqrt(n_in)
        w = torch.empty(K, n_in, n_out, dtype=dtype)
        b = torch.empty(K, 1, n_out, dtype=dtype)
        for k, g in enumerate(generators):
            w[k].uniform_(-bound, bound, generator=g)
            b[k].uniform_(-bound, bound, generator=g)
        self.weight = nn.Parameter(w)
        self.bias = nn.Parameter(b)

    def forward(self, x: Tensor) -> Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class BatchedMLP(nn.Module):
    """Linear layers with ReLU between them (none after the last)."""

    def __init__(self, K: int, sizes: Sequence[int], generators: Sequence[torch.Generator], dtype=torch.float32):
        super().__init__()
        self.layers = nn.ModuleList(BatchedLinear(K, a, b, generators, dtype) for a, b in zip(sizes[:-1], sizes[1:]))

    def forward(self, x: Tensor) -> Tensor:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                x = torch.relu(x)
        return x


def sinusoidal_embedding(g: Tensor, dim: int) -> Tensor:
    """Transformer-style embedding of the denoising step g: [sin(g f_i), cos(g f_i)], f_i = 10000^(-i/(dim/2))."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=g.dtype, device=g.device) / half)
    arg = g[..., None] * freqs
    return torch.cat([torch.sin(arg), torch.cos(arg)], dim=-1)


class Denoiser(nn.Module):
    """eps_eta(x_g, g, s) of the diffusion actor (Section V-A-2 of the paper, MODEL.md).

    The step index g goes through a sinusoidal embedding, FC 16 (ReLU) and FC 8; it is concatenated
    with x_g and the state s and passed through three FC layers (ReLU except the last) of width `hidden`.
    """

    def __init__(self, K: int, obs_dim: int, act_dim: int, generators: Sequence[torch.Generator],
                 hidden: int = 256, t_dim: int = 16, dtype=torch.float32):
        super().__init__()
        self.t_dim = t_dim
        self._emb: dict = {}
        self.time_mlp = BatchedMLP(K, [t_dim, 16, 8], generators, dtype)
        self.mid = BatchedMLP(K, [act_dim + 8 + obs_dim, hidden, hidden, act_dim], generators, dtype)

    def forward(self, x: Tensor, g: int, s: Tensor) -> Tensor:
        K, B, _ = x.shape
        key = (g, x.dtype, x.device)
        if key not in self._emb:  # the embedding of a step index is a constant
            self._emb[key] = sinusoidal_embedding(torch.full((K, 1), float(g), dtype=x.dtype, device=x.device), self.t_dim)
        t = self.time_mlp(self._emb[key]).expand(K, B, -1)
        return self.mid(torch.cat([x, t, s], dim=-1))


class MLPActor(nn.Module):
    """DDPG's deterministic actor: s -> 256 -> 256 -> tanh, in [-1, 1]^A."""

    def __init__(self, K: int, obs_dim: int, act_dim: int, generators, hidden: int = 256, dtype=torch.float32):
        super().__init__()
        self.net = BatchedMLP(K, [obs_dim, hidden, hidden, act_dim], generators, dtype)

    def forward(self, s: Tensor) -> Tensor:
        return torch.tanh(self.net(s))


class Critic(nn.Module):
    """Q(s, a): [s, a] -> 256 -> 256 -> 1 (ReLU), batched over agents -> (K, B)."""

    def __init__(self, K: int, obs_dim: int, act_dim: int, generators, hidden: int = 256, dtype=torch.float32):
        super().__init__()
        self.net = BatchedMLP(K, [obs_dim + act_dim, hidden, hidden, 1], generators, dtype)

    def forward(self, s: Tensor, a: Tensor) -> Tensor:
        return self.net(torch.cat([s, a], dim=-1)).squeeze(-1)


class GaussianActor(nn.Module):
    """SAC's squashed Gaussian policy: a = tanh(mu + sigma xi), with its log-density (Haarnoja et al. 2018)."""

    LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # clamped, as the SAC paper's code and Stable-Baselines3 do

    def __init__(self, K: int, obs_dim: int, act_dim: int, generators, hidden: int = 256, dtype=torch.float32):
        super().__init__()
        self.act_dim = act_dim
        self.net = BatchedMLP(K, [obs_dim, hidden, hidden, 2 * act_dim], generators, dtype)

    def forward(self, s: Tensor, xi: Tensor | None) -> tuple[Tensor, Tensor]:
        """Action (K, B, A) and log pi (K, B); xi ~ N(0, I) of the action's shape, or None for the mean."""
        out = self.net(s)
        mu, log_std = out[..., : self.act_dim], out[..., self.act_dim:]
        log_std = log_std.clamp(self.LOG_STD_MIN, self.LOG_STD_MAX)
        u = mu if xi is None else mu + log_std.exp() * xi
        a = torch.tanh(u)
        if xi is None:
            return a, torch.zeros(a.shape[:-1], dtype=a.dtype, device=a.device)
        # log N(u; mu, sigma) - sum log(1 - tanh(u)^2), the latter in a stable form.
        logp = (-0.5 * xi.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        logp = logp - (2 * (math.log(2) - u - nn.functional.softplus(-2 * u))).sum(-1)
        return a, logp
