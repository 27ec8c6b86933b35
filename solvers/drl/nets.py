"""Networks batched over K independent agents: every weight has a leading agent dimension.

K agents of one shape run as one batched matmul (`torch.baddbmm`) instead of K small ones; a single
agent is K = 1. Each agent's parameters are initialised from its own `torch.Generator`, in a fixed
order, so agent k is the same network whether it is trained alone or beside others.
"""

from __future__ import annotations

import copy
import math
from typing import Sequence

import torch
from torch import Tensor, nn

__all__ = ["BatchedLinear", "BatchedMLP", "batched_mlp", "sinusoidal_embedding", "Denoiser", "BoundDenoiser",
           "MLPActor", "Critic", "GaussianActor", "ActionFeatures", "ActionHead", "ChannelBeamHead", "SplitCritic", "make_critic",
           "frozen_view", "use_real_arithmetic"]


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
    """Linear layers with ReLU between them (none after the last); with ``layer_norm``, each hidden
    layer is normalised over its features (no affine part) before the ReLU, as in critics with LayerNorm."""

    def __init__(self, K: int, sizes: Sequence[int], generators: Sequence[torch.Generator], dtype=torch.float32,
                 layer_norm: bool = False):
        super().__init__()
        self.layers = nn.ModuleList(BatchedLinear(K, a, b, generators, dtype) for a, b in zip(sizes[:-1], sizes[1:]))
        self.layer_norm = layer_norm

    def params(self) -> list[Tensor]:
        """[b_1, W_1, b_2, W_2, ...], the layers' parameters in the order `batched_mlp` takes them
        (read from the layers' parameter dicts: this runs at every forward pass)."""
        return [t for layer in self.layers._modules.values()
                for t in (layer._parameters["bias"], layer._parameters["weight"])]

    def forward(self, x: Tensor) -> Tensor:
        return batched_mlp(x, self.params(), self.layer_norm)


def batched_mlp(x: Tensor, params: Sequence[Tensor], layer_norm: bool = False) -> Tensor:
    """The forward pass of `BatchedMLP`: layers h = baddbmm(b, h, W) for params [b_1, W_1, b_2, W_2, ...],
    ReLU (after a LayerNorm, with ``layer_norm``) between them. A bias may be any tensor that
    broadcasts to the layer's output (K, B, out)."""
    n = len(params) // 2
    for i in range(n):
        x = torch.baddbmm(params[2 * i], x, params[2 * i + 1])
        if i < n - 1:
            if layer_norm:
                x = nn.functional.layer_norm(x, x.shape[-1:])
            x = torch.relu(x)
    return x


def sinusoidal_embedding(g: Tensor, dim: int) -> Tensor:
    """Transformer-style embedding of the denoising step g: [sin(g f_i), cos(g f_i)], f_i = 10000^(-i/(dim/2))."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=g.dtype, device=g.device) / half)
    arg = g[..., None] * freqs
    return torch.cat([torch.sin(arg), torch.cos(arg)], dim=-1)


class Denoiser(nn.Module):
    """eps_eta(x_g, g, s) of the diffusion actor (Section V-A-2 of the paper, docs/model.md).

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

    def step_embedding(self, steps: Sequence[int], K: int, dtype, device) -> Tensor:
        """(K, len(steps), t_dim): the sinusoidal embeddings of the steps, a constant computed once
        (filled before any compile: a compiled graph guards on this cache's contents)."""
        key = (tuple(steps), dtype, torch.device(device))
        emb = self._emb.get(key)
        if emb is None:
            emb = self._emb[key] = torch.cat(
                [sinusoidal_embedding(torch.full((K, 1), float(g), dtype=dtype, device=device), self.t_dim)
                 for g in steps], dim=1)
        return emb

    def bind(self, s: Tensor, steps: Sequence[int]) -> "BoundDenoiser":
        """eps(x, g) = forward(x, g, s) for the steps g in `steps`, with what does not change along a
        reverse chain computed once: the time MLP of all the steps (one batched call) and the parts of
        the first layer that see t and s. The first layer's weight is split by rows as its input
        [x, t, s] is: [x, t, s] W + b = x W_x + (t W_t + s W_s + b). The same function as `forward`,
        to floating-point rounding, in fewer and smaller operations."""
        K, B, S = s.shape
        emb = self.step_embedding(steps, K, s.dtype, s.device)
        t = batched_mlp(emb, self.time_mlp.params())  # (K, G, 8): the time MLP of every step
        p = self.mid.params()
        b1, w1 = p[0], p[1]
        w_x, w_t, w_s = w1.split([w1.shape[1] - t.shape[-1] - S, t.shape[-1], S], dim=1)
        # (K, G, B, H): s W_s + b + t_g W_t of every step g, one per step (unbind: one node in autograd)
        h = (torch.baddbmm(b1, s, w_s).unsqueeze(1) + torch.bmm(t, w_t).unsqueeze(2)).unbind(1)
        return BoundDenoiser(dict(zip(steps, h)), w_x, p[2:], self.mid.layer_norm)


class BoundDenoiser:
    """`Denoiser.bind`: eps(x, g) with the state, and each step's part of the first layer, fixed."""

    __slots__ = ("h", "w_x", "hidden", "last", "layer_norm")

    def __init__(self, h: dict, w_x: Tensor, rest: Sequence[Tensor], layer_norm: bool):
        self.h, self.w_x, self.layer_norm = h, w_x, layer_norm
        self.hidden = [(rest[i], rest[i + 1]) for i in range(0, len(rest) - 2, 2)]  # (b, W) of the middle layers
        self.last = (rest[-2], rest[-1])

    def _act(self, y: Tensor) -> Tensor:
        if self.layer_norm:
            y = nn.functional.layer_norm(y, y.shape[-1:])
        return torch.relu(y)

    def __call__(self, x: Tensor, g: int) -> Tensor:
        y = torch.baddbmm(self.h[g], x, self.w_x)
        for b, w in self.hidden:
            y = torch.baddbmm(b, self._act(y), w)
        b, w = self.last
        return torch.baddbmm(b, self._act(y), w)


class ActionHead:
    """How a deterministic actor's unbounded output u becomes an action in [-1, 1]^A (``HParams.actor_out``).

    ``"box"`` (the paper): tanh(u) for the MLP actor, clip(u, -1, 1) for the diffusion chain's x_0.
    ``"structured"`` **(choice)**, for the ISAC layout (M, N, L):
      * the beam entries as u_W / ||u_W||_2: the direction, which is all the full-power decoding keeps
        (every entry in [-1, 1], none at +-1 unless u_W is one-hot);
      * the phases wrapped, ((u + 1) mod 2) - 1, so that theta = pi (u + 1) mod 2 pi is periodic with
        no bound to saturate against;
      * the last two outputs are the UAV's velocity vector (u_x, u_y) in units of V_max: speed fraction
        f = tanh(|u|) and heading atan2(u_y, u_x), written
        into the action's speed and yaw entries as a_v = 2 f - 1 and a_yaw = heading / pi. In velocity
        coordinates hovering is the smooth point u = 0 (in (speed, yaw) it is a whole edge, where the
        yaw has no effect and so no gradient) and a wall is a half-plane of velocities.
    Without a layout (None) it is "box". ``penalty(u)`` (for ``HParams.action_l2``) is the mean square of
    what a box throws away: "box" tanh: u itself; "box" clip: the excess beyond +-1; "structured": the
    velocity's length beyond 2. The diffusion actor with a structured head leaves its last x_0
    estimate unclipped (`diffusion.reverse_chain`'s ``clip_last``): this head bounds it.
    """

    def __init__(self, kind: str, squash: str, layout: tuple[int, int, int] | None):
        if kind not in ("box", "structured"):
            raise ValueError(f"actor_out must be 'box' or 'structured', got {kind!r}")
        self.kind = kind if layout is not None else "box"
        self.squash = squash  # "tanh" (MLP actor) or "clip" (diffusion)
        if layout is not None:
            M, N, L = layout
            self.mn2, self.L = 2 * M * N, L

    def _box(self, u: Tensor) -> Tensor:
        return torch.tanh(u) if self.squash == "tanh" else u.clamp(-1.0, 1.0)

    @staticmethod
    def _wrap(x: Tensor) -> Tensor:
        return torch.remainder(x + 1.0, 2.0) - 1.0

    @staticmethod
    def _flight(f: Tensor, vx: Tensor, vy: Tensor) -> Tensor:
        """(a_v, a_yaw) of speed fraction f (..., 1) and a velocity direction (vx, vy)."""
        return torch.cat([2.0 * f - 1.0, torch.atan2(vy, vx) / math.pi], dim=-1)

    def __call__(self, u: Tensor) -> Tensor:
        if self.kind == "box":
            return self._box(u)
        w, ph, vel = u[..., : self.mn2], u[..., self.mn2: self.mn2 + self.L], u[..., -2:]
        parts = []
        if self.mn2:
            parts.append(w / w.pow(2).sum(-1, keepdim=True).add(1e-12).sqrt())
        f = torch.tanh(vel.pow(2).sum(-1, keepdim=True).sqrt())
        parts += [self._wrap(ph), self._flight(f, vel[..., :1], vel[..., 1:])]
        return torch.cat(parts, dim=-1)

    def perturb(self, a: Tensor, eps: Tensor) -> Tensor:
        """a + eps back in [-1, 1]^A: clipped (Eq. 42). "structured" wraps the phases and perturbs the
        velocity vector f (cos yaw, sin yaw) by eps_flight / 2 (a_v = 2 f - 1: the same scale), its length
        clipped to 1."""
        x = (a + eps).clamp(-1.0, 1.0)
        if self.kind == "box":
            return x
        ph = self._wrap(a[..., self.mn2: self.mn2 + self.L] + eps[..., self.mn2: self.mn2 + self.L])
        f, yaw = 0.5 * (a[..., -2:-1] + 1.0), math.pi * a[..., -1:]
        vx, vy = f * torch.cos(yaw) + 0.5 * eps[..., -2:-1], f * torch.sin(yaw) + 0.5 * eps[..., -1:]
        f2 = (vx.pow(2) + vy.pow(2)).sqrt().clamp(max=1.0)
        return torch.cat([x[..., : self.mn2], ph, self._flight(f2, vx, vy)], dim=-1)

    def penalty(self, u: Tensor) -> Tensor:
        """(K,): mean over batch and bounded entries of the pre-squash penalty."""
        if self.kind == "structured":
            r = u[..., -2:].pow(2).sum(-1, keepdim=True).sqrt()
            return (r - r.clamp(max=2.0)).pow(2).mean((-1, -2))
        x = u if self.squash == "tanh" else u - u.clamp(-1.0, 1.0)
        return x.pow(2).mean((-1, -2))


class MLPActor(nn.Module):
    """DDPG's deterministic actor: s -> 256 -> 256 -> u, then the action head (tanh: [-1, 1]^A)."""

    def __init__(self, K: int, obs_dim: int, act_dim: int, generators, hidden: int = 256, dtype=torch.float32,
                 head: ActionHead | None = None):
        super().__init__()
        self.net = BatchedMLP(K, [obs_dim, hidden, hidden, act_dim], generators, dtype)
        self.head = head or ActionHead("box", "tanh", None)

    def forward(self, s: Tensor, return_raw: bool = False) -> Tensor:
        u = self.net(s)
        return (self.head(u), u) if return_raw else self.head(u)


class Critic(nn.Module):
    """Q(s, a): [s, phi(a)] -> 256 -> 256 -> 1 (ReLU), batched over agents -> (K, B).

    ``feats`` is the critic's view of the action (`ActionFeatures`); None is the raw action (the paper)."""

    def __init__(self, K: int, obs_dim: int, act_dim: int, generators, hidden: int = 256, dtype=torch.float32,
                 feats: "ActionFeatures | None" = None, layer_norm: bool = False):
        super().__init__()
        self.feats = feats
        n_in = obs_dim + (act_dim if feats is None else feats.dim)
        self.net = BatchedMLP(K, [n_in, hidden, hidden, 1], generators, dtype, layer_norm)

    def forward(self, s: Tensor, a: Tensor) -> Tensor:
        if self.feats is not None:
            a = self.feats(a)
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


class ActionFeatures:
    """phi(a): what the critic sees of an ISAC action (``HParams.critic_input``), differentiable in a.

    The action layout is docs/model.md's: Re W (M N), Im W (M N), L phases, speed, yaw, all in [-1, 1].

    ``"raw"`` (the paper): phi(a) = a.
    ``"decoded"`` **(choice)**: what the environment does with a (`moisac.mdp.decode_action`), less the
    constants: W / ||W||_F scaled by sqrt(M N) (the beam's direction; its length is thrown away by the
    full-power decoding), cos and sin of theta = pi (a + 1) (a phase is periodic: a = -1 and +1 are the
    same phase), and the UAV's velocity in units of V_max with its speed fraction f = (a_v + 1) / 2,
    [f cos yaw, f sin yaw, f] (`flight`; hovering is one point, not an edge of yaw values). Size
    2 M N + 2 L + 3. ``flight(a)`` is the part that moves the UAV, what the flight head of `SplitCritic` sees. ``layout = (M, N, L)``; (0, 0, 0) for the flight-only hybrid's
    (speed, yaw) action. Shapes: a (..., A) -> (..., dim).
    """

    def __init__(self, layout: tuple[int, int, int], mode: str = "decoded"):
        if mode not in ("raw", "decoded"):
            raise ValueError(f"critic_input must be 'raw' or 'decoded', got {mode!r}")
        self.M, self.N, self.L = (int(x) for x in layout)
        self.mode = mode
        self.mn = self.M * self.N
        self.act_dim = 2 * self.mn + self.L + 2
        self.dim = self.act_dim if mode == "raw" else 2 * self.mn + 2 * self.L + 3
        self.flight_dim = 3

    def __call__(self, a: Tensor) -> Tensor:
        if self.mode == "raw":
            return a
        w = a[..., : 2 * self.mn]
        parts = []
        if self.mn:
            norm = w.pow(2).sum(-1, keepdim=True).add(1e-12).sqrt()
            parts.append(w * (math.sqrt(self.mn) / norm))
        th = math.pi * (a[..., 2 * self.mn: 2 * self.mn + self.L] + 1.0)
        parts += [torch.cos(th), torch.sin(th), self.flight(a)]
        return torch.cat(parts, dim=-1)

    def flight(self, a: Tensor) -> Tensor:
        """The velocity in units of V_max and the speed fraction: [f cos yaw, f sin yaw, f], f = (a_v + 1) / 2."""
        f, yaw = 0.5 * (a[..., -2:-1] + 1.0), math.pi * a[..., -1:]
        return torch.cat([f * torch.cos(yaw), f * torch.sin(yaw), f], dim=-1)


class ChannelBeamHead(nn.Module):
    """r^(s, a) = alpha_R(s) R^ + alpha_G(s) 10 log10 G^ + beta(s): the slot's beam reward in the form of
    Eqs. 11, 14 and 17, on channels learned as functions of the state (``HParams.beam_head = "channel"``).

    A network of the state alone outputs, per agent and state, complex g (N, M), u (N, L), B (L, M) and
    c (L) and the reals alpha_R, alpha_G (through softplus) and beta. With W the action's beam scaled to
    unit Frobenius norm (the decoding's full power is absorbed into the learned channels, as is the noise
    power) and v = exp(j theta), theta = pi (a + 1):
        h~_n = g_n + sum_l u_nl v_l B_l            (Eq. 7's composite row, B in the place of H_br)
        SINR_n = |h~_n w_n|^2 / (sum_{i != n} |h~_n w_i|^2 + 1),   R^ = sum_n log2(1 + SINR_n)
        G^ = sum_n |(sum_l c_l v_l B_l) w_n|^2      (Eq. 14, c in the place of conj(b))
    Nothing of the geometry is given: the channels are regressed, through this form, on the observed
    beam reward. The form is the model's (docs/model.md), so the gradient in (W, theta) has the structure of
    the true one wherever the learned channels fit. alpha and beta absorb the reward's weights and the
    gap between the rate at a mean channel and the mean rate over the Rician draws. s (K, B, S), a
    (K, B, 2 M N + L + 2) -> (K, B).
    """

    def __init__(self, K: int, obs_dim: int, layout: tuple[int, int, int], generators, hidden: int = 256,
                 dtype=torch.float32, layer_norm: bool = False, zeta_weights: bool = False):
        super().__init__()
        self.zeta_weights = bool(zeta_weights)  # HParams.beam_weights = "zeta": the shown weights scale alpha
        self.M, self.N, self.L = (int(x) for x in layout)
        if self.M * self.N * self.L == 0:
            raise ValueError("beam_head = 'channel' needs an action with a beam (W and theta)")
        M, N, L = self.M, self.N, self.L
        self.shapes = ((N, M), (N, L), (L, M), (L,))  # g, u, B, c
        self.n_complex = N * M + N * L + L * M + L
        self.net = BatchedMLP(K, [obs_dim, hidden, hidden, 2 * self.n_complex + 3], generators, dtype, layer_norm)

    def channels(self, s: Tensor) -> tuple[list[Tensor], Tensor, Tensor, Tensor]:
        """([g, u, B, c] complex, alpha_R, alpha_G, beta) of the states s (K, B, S)."""
        return self._channels(self.net(s))

    def _channels(self, o: Tensor) -> tuple[list[Tensor], Tensor, Tensor, Tensor]:
        n = self.n_complex
        z = torch.complex(o[..., :n], o[..., n:2 * n])
        out, i = [], 0
        for shp in self.shapes:
            size = math.prod(shp)
            out.append(z[..., i:i + size].reshape(z.shape[:-1] + shp))
            i += size
        alpha_r = nn.functional.softplus(o[..., 2 * n] + 0.55)  # 1.0 at a zero output
        alpha_g = 0.1 * nn.functional.softplus(o[..., 2 * n + 1] + 0.55)  # 0.1: eta2 per dB
        return out, alpha_r, alpha_g, o[..., 2 * n + 2]

    real = False
    """Compute `terms` in real arithmetic (`_terms_real`, what ``HParams.update = "compiled"`` sets: torch's
    compiler generates no code for complex tensors) or in complex (`_terms_complex`, the baseline path).
    The same function to float rounding."""

    def state_features(self, s: Tensor) -> Tensor:
        """The network's output at the states s (K, B, S) -> (K, B, 2 n_complex + 3): everything of the
        head that depends on s alone (`forward`'s ``o``; ``HParams.joint_step`` shares it between losses)."""
        return self.net(s)

    def terms(self, s: Tensor, a: Tensor, o: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """(R^, G^, alpha_R, alpha_G, beta), each (K, B); `o` the `state_features` of s, if computed already.
        With ``zeta_weights`` the state's last three entries are the weights zeta it shows (a
        weight-conditioned agent's, moisac.wrappers.ZetaConditionedVecEnv) and scale alpha_R and alpha_G."""
        o = self.net(s) if o is None else o
        R, G, alpha_r, alpha_g, beta = self._terms_real(o, a) if self.real else self._terms_complex(o, a)
        if self.zeta_weights:
            alpha_r, alpha_g = alpha_r * s[..., -3], alpha_g * s[..., -2]
        return R, G, alpha_r, alpha_g, beta

    def _terms_complex(self, o: Tensor, a: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        M, N, L = self.M, self.N, self.L
        mn = M * N
        (g, u, B, c), alpha_r, alpha_g, beta = self._channels(o)
        W = torch.complex(a[..., :mn], a[..., mn:2 * mn]).reshape(a.shape[:-1] + (M, N))
        W = W / (W.abs().pow(2).sum((-2, -1), keepdim=True) + 1e-12).sqrt()
        th = math.pi * (a[..., 2 * mn:2 * mn + L] + 1.0)
        v = torch.polar(torch.ones_like(th), th)  # (K, B, L)
        vB = v[..., :, None] * B  # (K, B, L, M): v_l B_l
        Hc = g + u @ vB  # (K, B, N, M)
        P = (Hc @ W).abs().pow(2)  # P[n, i] = |h~_n w_i|^2
        sig = torch.diagonal(P, dim1=-2, dim2=-1)
        R = torch.log2(1.0 + sig / (P.sum(-1) - sig + 1.0)).sum(-1)
        cv = (c[..., None, :] @ vB)[..., 0, :]  # (K, B, M)
        G = (cv[..., None, :] @ W)[..., 0, :].abs().pow(2).sum(-1)
        return R, G, alpha_r, alpha_g, beta


    def _terms_real(self, o: Tensor, a: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """`_terms_complex` in real arithmetic and two matrix products per sample. A complex product
        X Y is [Re X | Im X] [[Re Y, Im Y], [-Im Y, Re Y]] = [Re XY | Im XY]; the row c^T (v B) rides
        along under the N rows of u (v B), with a zero row under g:
            [h~ ; c^T vB] = [g ; 0] + [u ; c^T] (v B)      (N + 1, M), complex
            Z = [h~ ; c^T vB] W                            (N + 1, N): |Z_ni|^2 = P[n, i], |Z_Ni|^2 the gain's terms
        """
        M, N, L = self.M, self.N, self.L
        mn = M * N
        lead = o.shape[:-1]
        # One split of the network's output (its backward is one concatenation; a slice's backward writes
        # its gradient into a zero tensor of the whole output, one per slice): Re, then Im, of g, u, B, c.
        sizes = (N * M, N * L, L * M, L)
        gr, ur, Br, cr, gi, ui, Bi, ci, o_r, o_g, beta = o.split(sizes + sizes + (1, 1, 1), dim=-1)
        Br, Bi = Br.reshape(lead + (L, M)), Bi.reshape(lead + (L, M))
        alpha_r = nn.functional.softplus(o_r[..., 0] + 0.55)
        alpha_g = 0.1 * nn.functional.softplus(o_g[..., 0] + 0.55)
        w = a[..., :2 * mn]
        w = w / (w.pow(2).sum(-1, keepdim=True) + 1e-12).sqrt()  # [Re W | Im W] / ||W||_F
        Wr, Wi = w[..., :mn].reshape(lead + (M, N)), w[..., mn:].reshape(lead + (M, N))
        th = math.pi * (a[..., 2 * mn:2 * mn + L] + 1.0)
        vr, vi = torch.cos(th)[..., None], torch.sin(th)[..., None]
        vBr, vBi = vr * Br - vi * Bi, vr * Bi + vi * Br  # v_l B_l, (L, M)
        U = torch.cat([torch.cat([ur.reshape(lead + (N, L)), ui.reshape(lead + (N, L))], -1),
                       torch.cat([cr, ci], -1)[..., None, :]], -2)  # [Re | Im] of [u ; c^T], (N + 1, 2L)
        VB = torch.cat([torch.cat([vBr, vBi], -1), torch.cat([-vBi, vBr], -1)], -2)  # (2L, 2M)
        G0 = torch.cat([torch.cat([gr.reshape(lead + (N, M)), gi.reshape(lead + (N, M))], -1),
                        o.new_zeros(lead + (1, 2 * M))], -2)
        H = G0 + U @ VB  # (N + 1, 2M)
        Wb = torch.cat([torch.cat([Wr, Wi], -1), torch.cat([-Wi, Wr], -1)], -2)  # (2M, 2N)
        Z = H @ Wb  # (N + 1, 2N): [Re | Im]
        P = Z[..., :N].pow(2) + Z[..., N:].pow(2)
        Pu = P[..., :N, :]
        sig = torch.diagonal(Pu, dim1=-2, dim2=-1)
        R = torch.log2(1.0 + sig / (Pu.sum(-1) - sig + 1.0)).sum(-1)
        G = P[..., N, :].sum(-1)
        return R, G, alpha_r, alpha_g, beta[..., 0]

    def forward(self, s: Tensor, a: Tensor, o: Tensor | None = None) -> Tensor:
        R, G, alpha_r, alpha_g, beta = self.terms(s, a, o)
        return alpha_r * R + alpha_g * 10.0 * torch.log10(G + 1e-6) + beta


class SplitCritic(nn.Module):
    """Q(s, a) = r^(s, a) + C(s, a_flight): the slot's beam reward plus the value of the flight.

    The beam (W, theta) changes the slot's rate and gain but never the next state, which only the
    speed and yaw set (Eq. 15); so Q(s, a) = E[r_beam | s, a] + E[r_flight + gamma V(s') | s, v, yaw]
    holds exactly, with r_beam = zeta1 eta1 R^U + zeta2 eta2 G' and r_flight = zeta3 eta3 E' - PV.
    The beam head r^ (s, phi(a)) -> 1 is a regression on the observed r_beam (no bootstrap); the flight
    head C (s, phi_flight(a)) -> 1 is learned by TD and sees the speed and yaw only, so the boundary
    cliff (PV = 50) is learned where the beam is not. ``forward`` is the total, (K, B).
    """

    def __init__(self, K: int, obs_dim: int, feats: ActionFeatures, generators, hidden: int = 256,
                 dtype=torch.float32, layer_norm: bool = False, beam_head: str = "mlp", beam_weights: str = "learned"):
        super().__init__()
        self.feats = feats
        if beam_weights != "learned" and beam_head != "channel":
            raise ValueError(f"beam_weights = {beam_weights!r} needs beam_head = 'channel', got {beam_head!r}")
        if beam_head == "channel":  # the beam reward's own form on learned channels (ChannelBeamHead)
            self.beam = ChannelBeamHead(K, obs_dim, (feats.M, feats.N, feats.L), generators, hidden, dtype, layer_norm,
                                        zeta_weights=beam_weights == "zeta")
        elif beam_head == "mlp":
            self.beam = BatchedMLP(K, [obs_dim + feats.dim, hidden, hidden, 1], generators, dtype, layer_norm)
        else:
            raise ValueError(f"beam_head must be 'mlp' or 'channel', got {beam_head!r}")
        self.beam_head = beam_head
        self.flight = BatchedMLP(K, [obs_dim + feats.flight_dim, hidden, hidden, 1], generators, dtype, layer_norm)

    def state_features(self, s: Tensor) -> Tensor | None:
        """What of the critic depends on the states s alone and is worth computing once for several
        actions: the channel head's network output (`ChannelBeamHead.state_features`), else None."""
        return self.beam.state_features(s) if self.beam_head == "channel" else None

    def parts(self, s: Tensor, a: Tensor, feats: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """(r^(s, a), C(s, a_flight)), each (K, B); `feats` the `state_features` of s, if computed already."""
        if self.beam_head == "channel":
            rb = self.beam(s, a, feats)
        else:
            rb = self.beam(torch.cat([s, self.feats(a)], dim=-1)).squeeze(-1)
        c = self.flight(torch.cat([s, self.feats.flight(a)], dim=-1)).squeeze(-1)
        return rb, c

    def forward(self, s: Tensor, a: Tensor, feats: Tensor | None = None) -> Tensor:
        rb, c = self.parts(s, a, feats)
        return rb + c


def make_critic(K: int, obs_dim: int, act_dim: int, generators, hp, layout, dtype=torch.float32) -> nn.Module:
    """The critic ``hp`` asks for (``hp.critic``, ``hp.critic_input``, ``hp.critic_layer_norm``).

    ``layout = (M, N, L)`` of the ISAC action (`ActionFeatures`), or None for an action of no known
    layout (the Pendulum sanity check), which gets the paper's critic on the raw action."""
    if layout is None:
        return Critic(K, obs_dim, act_dim, generators, hp.hidden, dtype, layer_norm=hp.critic_layer_norm)
    feats = ActionFeatures(layout, hp.critic_input)
    if feats.act_dim != act_dim:
        raise ValueError(f"action layout {tuple(layout)} has {feats.act_dim} entries, the action {act_dim}")
    if hp.critic == "split":
        return SplitCritic(K, obs_dim, feats, generators, hp.hidden, dtype, layer_norm=hp.critic_layer_norm,
                           beam_head=hp.beam_head, beam_weights=hp.beam_weights)
    if hp.beam_head != "mlp":
        raise ValueError(f"beam_head = {hp.beam_head!r} needs critic = 'split', got critic = {hp.critic!r}")
    return Critic(K, obs_dim, act_dim, generators, hp.hidden, dtype, feats=None if feats.mode == "raw" else feats,
                  layer_norm=hp.critic_layer_norm)


def frozen_view(module: nn.Module) -> nn.Module:
    """A copy of `module` whose parameters are aliases of the module's own, detached and not requiring
    grad: it computes the same function at every moment (the optimiser updates the shared storage in
    place), and a loss through it gives no gradient to the module's weights. The actor's step reads the
    critic through such a view, so that a compiled backward computes no critic weight gradients that
    would be thrown away (the eager engine prunes them by ``inputs=``)."""
    view = copy.deepcopy(module)
    for mv, mo in zip(view.modules(), module.modules()):
        for name, p in mo._parameters.items():
            if p is not None:
                mv._parameters[name] = nn.Parameter(p.detach(), requires_grad=False)
    return view


def use_real_arithmetic(*modules: nn.Module) -> None:
    """Every `ChannelBeamHead` inside `modules` computes in real arithmetic (`ChannelBeamHead.real`)."""
    for module in modules:
        for m in module.modules():
            if isinstance(m, ChannelBeamHead):
                m.real = True
