"""Pieces shared by the DRL agents: hyperparameters, per-agent random streams, soft updates."""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass
from typing import Any, Literal, Mapping, Sequence

import torch
from torch import Tensor, nn

from moisac.scenario import ConfigError, coerce  # one type checker for every config in the project

__all__ = ["HParams", "make_generators", "randn", "soft_update", "resolve_dtype"]


@dataclass(frozen=True)
class HParams:
    """Hyperparameters of every DRL method. Paper values where it gives them (Table I, Sec. V-A);
    the rest are **(choice)** defaults, each overridable (``--hp name=value``)."""

    algo: Literal["gdmddpg", "sac"] = "gdmddpg"  # the agent class; presets set the switches below
    actor: Literal["diffusion", "mlp"] = "diffusion"  # GDMDDPG switch: diffusion (GDM) or MLP actor
    exploration_noise: bool = True  # GDMDDPG switch: the TD3-style noise perturbation (Eq. 42)
    replay: Literal["uniform", "per", "ere", "rper"] = "rper"  # GDMDDPG switch: replay sampling
    actor_lr: float = 5e-4  # the best learning rate of Fig. 4(a)
    critic_lr: float = 5e-4
    gamma: float = 0.99
    tau: float = 0.005  # soft target update epsilon (Eq. 29)
    batch_size: int = 128  # B
    buffer_size: int = 100_000  # B_max
    hidden: int = 256  # denoiser, MLP actor and critic widths (choice for the denoiser)
    diffusion_steps: int = 5  # G (choice)
    schedule: Literal["vp", "linear", "cosine"] = "vp"
    # (choice) clip the x_0 estimate inside each reverse step, as the reference GDM implementation
    # does (see diffusion.reverse_chain); False is MODEL.md's literal Eq. 39, which with the VP
    # schedule saturates ~94% of the untrained actor's outputs at +-1, where the clip has no gradient.
    clip_denoised: bool = True
    noise_sigma: float = 0.2  # sigma^ of Eq. 42 (choice)
    noise_clip: float = 0.5  # b of Eq. 42 (choice)
    # (choice) the noise perturbation's sigma on the beam entries (W, theta) is beam_noise_scale *
    # noise_sigma; the speed and yaw keep noise_sigma. 1 is the paper (one sigma for every entry).
    beam_noise_scale: float = 1.0
    f_min: int = 3000  # RPER F_min (Table I)
    rho: float = 0.996  # ERE recency (MODEL.md)
    beta1: float = 0.6
    beta2_start: float = 0.4
    beta2_end: float = 1.0
    learning_starts: int = 1000  # (choice) transitions collected with uniform random actions before updates
    updates_per_step: int = 1  # one update per slot, as the paper
    sac_init_alpha: float = 1.0  # (choice) SAC's initial temperature, learned towards target entropy -A
    alpha_lr: float = 5e-4
    # (choice) weight-conditioned training (TrainSpec.conditioning = "zeta"): each episode's zeta is drawn from
    # Dirichlet(zeta_alpha, zeta_alpha, zeta_alpha); 1 is uniform on the simplex, < 1 favours its corners.
    zeta_alpha: float = 1.0
    # -- how the learners cope with this task (issue 10); the paper's form is the first value of each --
    # (choice) the critic's structure: "mlp" is the paper's one network Q(s, a); "split" is
    # Q = r^(s, a) + C(s, speed, yaw), exact because the beam never moves the UAV (nets.SplitCritic).
    critic: Literal["mlp", "split"] = "split"
    # (choice) what the critic sees of the action: "raw" entries (the paper) or "decoded" ones,
    # W / ||W||_F and cos / sin of every phase and of the yaw (nets.ActionFeatures).
    critic_input: Literal["raw", "decoded"] = "decoded"
    critic_layer_norm: bool = False  # LayerNorm on the critic's hidden layers
    n_step: int = 1  # n-step TD targets (replay.ReplayBuffer._n_step); 1 is the paper's one-step target
    # (choice) how a deterministic actor's output becomes an action: "box" (the paper: tanh for the MLP
    # actor, the final clip for the diffusion chain) or "structured" (the beam's direction, phases and
    # yaw wrapped modulo their period, the speed boxed; nets.ActionHead). SAC keeps its tanh.
    actor_out: Literal["box", "structured"] = "structured"
    # Weight of a penalty action_l2 * mean(u^2) on the actor's pre-squash output u where a box bounds
    # it (the MLP actor's pre-tanh values, the diffusion chain's excess beyond +-1); 0 is the paper.
    action_l2: float = 0.0
    # (choice) the diffusion actor's nonlinearity on the predicted eps: "tanh" is the paper's Eq. 39;
    # "none" as GDMOPT and Diffusion-QL (a bounded eps cannot cancel the chain's noise, so the actor
    # stays noisy and saturates; x_0 is still clipped inside the chain with clip_denoised).
    eps_squash: Literal["tanh", "none"] = "none"

    def with_overrides(self, d: Mapping[str, Any], prefix: str = "hp") -> "HParams":
        hints = typing.get_type_hints(HParams)
        vals = {}
        for k, v in d.items():
            if k not in hints:
                raise ConfigError(f"{prefix}.{k}", v, f"one of the hyperparameters {sorted(hints)}")
            vals[k] = coerce(f"{prefix}.{k}", v, hints[k])
        out = dataclasses.replace(self, **vals)
        out.validate(prefix)
        return out

    def validate(self, prefix: str = "hp") -> None:
        pos = ["actor_lr", "critic_lr", "alpha_lr", "batch_size", "buffer_size", "hidden", "diffusion_steps",
               "f_min", "updates_per_step", "sac_init_alpha", "zeta_alpha", "n_step"]
        for name in pos:
            v = getattr(self, name)
            if not (v > 0 and v == v and v != float("inf")):
                raise ConfigError(f"{prefix}.{name}", v, "a finite number > 0")
        for name in ("gamma", "tau", "rho"):
            v = getattr(self, name)
            if not 0 < v <= 1:
                raise ConfigError(f"{prefix}.{name}", v, "a number in (0, 1]")
        for name in ("noise_sigma", "noise_clip", "learning_starts", "action_l2", "beam_noise_scale"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{prefix}.{name}", getattr(self, name), "a number >= 0")


def resolve_dtype(name: str) -> torch.dtype:
    return {"float32": torch.float32, "float64": torch.float64}[name]


def make_generators(seeds: Sequence[int], device: torch.device | str = "cpu") -> list[torch.Generator]:
    """One torch generator per agent, seeded from the agent's seed (its only source of randomness)."""
    gens = []
    for s in seeds:
        g = torch.Generator(device=device)
        g.manual_seed(int(s) * 7919 + 1)
        gens.append(g)
    return gens


def randn(gens: Sequence[torch.Generator], shape: tuple[int, ...], dtype, device) -> Tensor:
    """Standard normals (K, *shape), agent k's from generator k only."""
    return torch.stack([torch.randn(shape, generator=g, dtype=dtype, device=device) for g in gens])


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """theta' <- tau theta + (1 - tau) theta' (Eq. 29)."""
    tp, sp = list(target.parameters()), list(source.parameters())
    torch._foreach_lerp_(tp, sp, tau)
