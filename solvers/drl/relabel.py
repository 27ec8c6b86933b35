"""Weight relabelling for a weight-conditioned agent (`HParams.zeta_relabel`, beyond the paper).

A conditioned agent sees its reward weight zeta as the last 3 entries of the state (moisac.wrappers.
ZetaConditionedVecEnv, docs/drl.md). No weight moves the UAV, the users or the channel, so a stored
transition (s, a, s') is as valid under any other weight zeta~, with the reward of Eq. 24 recomputed from
the terms the environment reported before the weight (``info["reward_basis"]``, b = [eta1 R^U, eta2 G',
eta3 E', -PV violation]):

    s~[-3:] = s~'[-3:] = zeta~ ~ Dirichlet(alpha, alpha, alpha)
    r~      = zeta~1 b1 + zeta~2 b2 + zeta~3 b3 + b4
    r~_beam = zeta~1 b1 + zeta~2 b2                       (the beam's part, for the split critic)

For a fraction f of each batch (a Bernoulli draw per sample); the rest keeps its episode's weight and
its stored reward. Every transition then trains the critic at many weights instead of one, as CAPQL
(Lu et al., ICLR 2023) and Envelope Q-learning (Yang et al., NeurIPS 2019) sample their update weights
independently of the behaviour's. The draws come from the agents' replay-sampling generators (agent k's
from its own), so a run stays reproducible and resumes exactly.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from scipy.special import gammaincinv

from .replay import Batch

__all__ = ["relabel_zeta", "dirichlet_from_uniform"]


def dirichlet_from_uniform(u: np.ndarray, alpha: float) -> np.ndarray:
    """Dirichlet(alpha, ..., alpha) samples from uniforms u (..., 3) in [0, 1), by the inverse CDF of
    Gamma(alpha) (scipy.special.gammaincinv) and normalisation; (..., 3), each row on the simplex."""
    g = gammaincinv(alpha, np.clip(u, 1e-12, 1.0 - 1e-12))
    return g / g.sum(axis=-1, keepdims=True)


def relabel_zeta(batch: Batch, fraction: float, alpha: float, generators: Sequence[torch.Generator]) -> Batch:
    """The batch with a fraction of its samples moved to a fresh weight (module docstring).

    batch: a `Batch` with ``basis`` (K, B, 4) and states (K, B, S) whose last 3 entries are zeta;
    fraction in [0, 1]; alpha > 0 (HParams.zeta_alpha); one torch generator per agent (K). Returns a
    new `Batch` (the same tensors where nothing changes: fraction 0 returns `batch` itself)."""
    if fraction <= 0:
        return batch
    if batch.basis is None:
        raise ValueError("zeta relabelling needs the reward's terms (a ReplayBuffer made with n_basis = 4)")
    K, B, _ = batch.obs.shape
    u = torch.stack([torch.rand(B, 4, generator=g, device=g.device, dtype=torch.float64) for g in generators])
    u = u.cpu().numpy()
    new = torch.as_tensor(dirichlet_from_uniform(u[..., :3], alpha), dtype=batch.obs.dtype, device=batch.obs.device)
    keep = torch.as_tensor(u[..., 3] >= fraction, device=batch.obs.device)  # (K, B): keeps its own weight
    zeta = torch.where(keep[..., None], batch.obs[..., -3:], new)
    b = batch.basis
    rew = torch.where(keep, batch.rew, (zeta * b[..., :3]).sum(-1) + b[..., 3])
    rew_beam = torch.where(keep, batch.rew_beam, zeta[..., 0] * b[..., 0] + zeta[..., 1] * b[..., 1])
    obs = torch.cat([batch.obs[..., :-3], zeta], dim=-1)
    next_obs = torch.cat([batch.next_obs[..., :-3], zeta], dim=-1)
    return batch._replace(obs=obs, next_obs=next_obs, rew=rew, rew_beam=rew_beam)
