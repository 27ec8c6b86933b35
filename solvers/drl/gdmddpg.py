"""GDMDDPG (Algorithm 1 of the paper) and its ablations, for K agents trained as one computation.

Three switches (`HParams`): the actor is the conditional diffusion model (GDM, Eqs. 35-41) or an MLP;
the exploration noise perturbation (Eq. 42) is on or off; replay is uniform, PER, ERE or RPER (Eqs. 43-47).
DDPG is (mlp, noise on, uniform), as the paper runs it; GDMDDPG is (diffusion, on, rper).

Per update, for every agent at once (Eqs. 26-29, 47), with the paper's critic (hp.critic = "mlp"):
    y      = r + gamma (1 - done) Q'(s', mu'(s'))           (hp.twin_critic: min(Q1', Q2')(s', mu'(s')),
                                                              both critics regress on y, TD3)
    L_Q    = mean_b c_b (Q(s_b, a_b) - y_b)^2                (c_b = 1 unless PER/RPER)
    L_mu   = -mean_b Q(s_b, mu(s_b)) + lambda mean_b |u_b|^2  (through all G denoising steps; u the
                                                               pre-squash action, lambda = hp.action_l2)
    theta' <- tau theta + (1 - tau) theta'
With the split critic (hp.critic = "split", nets.SplitCritic: Q = r^(s, a) + C(s, speed, yaw)), the
reward r = r_beam + r_flight is learned in two parts:
    y_C    = r_flight + gamma (1 - done) Q'(s', mu'(s'))
    L_Q    = mean_b c_b [(r^(s_b, a_b) - r_beam_b)^2 + (C(s_b, a_b) - y_C_b)^2]

`update` reads as those lines: `_critic_loss`, the critic's Adam step, `_actor_loss`, the actor's, the
soft update (with ``hp.joint_step``: both losses from the same parameters in `_joint_loss`, one backward
pass, both steps, the soft update). With ``compiled`` (``HParams.update``) the two losses run as `torch.compile` graphs, and the
actor's loss reads the critic through a frozen view (the same values; no critic weight gradients).
"""

from __future__ import annotations

import copy
from typing import Sequence

import torch
from torch import Tensor

from .common import Compiled, HParams, SoftUpdate, make_generators, randn, td_target
from .diffusion import Schedule, StackedSchedule, reverse_chain_raw
from .nets import ActionHead, Denoiser, MLPActor, frozen_view, make_critic, use_real_arithmetic
from .optim import BatchedAdam, step_together

__all__ = ["GDMDDPG"]


class DiffusionActor(torch.nn.Module):
    """mu(s): the reverse chain of the conditional denoiser; all its noise is drawn per agent."""

    def __init__(self, K, obs_dim, act_dim, gens, hp: HParams, dtype, schedules: Sequence[str] | None = None,
                 device="cpu", layout=None):
        super().__init__()
        self.denoiser = Denoiser(K, obs_dim, act_dim, gens, hidden=hp.hidden, dtype=dtype)
        if schedules is None or len(set(schedules)) == 1:
            self.schedule = Schedule.make(schedules[0] if schedules else hp.schedule, hp.diffusion_steps)
        else:  # one noise schedule per agent (the Fig. 4(b) sweep as one job)
            self.schedule = StackedSchedule([Schedule.make(k, hp.diffusion_steps) for k in schedules], dtype, device)
        self.act_dim = act_dim
        self.clip_denoised = hp.clip_denoised
        self.squash = hp.eps_squash == "tanh"
        self.head = ActionHead(hp.actor_out, "clip", layout)
        self.steps = tuple(range(self.schedule.G, 0, -1))  # the chain's step indices g = G..1

    def forward(self, s: Tensor, noise: Tensor, return_raw: bool = False) -> Tensor:
        """s (K, B, S); noise (K, G, B, A) -> a (K, B, A) (and x_0 before the action head, if asked)."""
        # A structured head bounds x_0 itself, so the last step's x_0 estimate is left unclipped.
        eps = self.denoiser.bind(s, self.steps)  # = lambda x, g: self.denoiser(x, g, s)
        x0 = reverse_chain_raw(eps, self.schedule, noise.transpose(0, 1), clip_denoised=self.clip_denoised,
                               squash=self.squash, clip_last=self.head.kind == "box")
        a = self.head(x0)
        return (a, x0) if return_raw else a


class GDMDDPG:
    """K independent agents; agent k draws only from its own generator (seeded by seeds[k])."""

    learns = True  # a `solvers.drl.agent.Agent` that learns

    def __init__(self, obs_dim: int, act_dim: int, hp: HParams, seeds: Sequence[int],
                 lrs: Sequence[tuple[float, float]] | None = None, device="cpu", dtype=torch.float32,
                 schedules: Sequence[str] | None = None, layout: tuple[int, int, int] | None = None,
                 compiled: bool | None = None):
        self.hp, self.K, self.obs_dim, self.act_dim = hp, len(seeds), obs_dim, act_dim
        self.device, self.dtype = torch.device(device), dtype
        init_gens = make_generators(seeds)  # CPU: the same initial weights on every device
        if hp.actor == "diffusion":
            self.actor = DiffusionActor(self.K, obs_dim, act_dim, init_gens, hp, dtype, schedules, self.device,
                                        layout)
        else:
            self.actor = MLPActor(self.K, obs_dim, act_dim, init_gens, hp.hidden, dtype,
                                  ActionHead(hp.actor_out, "tanh", layout))
        self.critic = make_critic(self.K, obs_dim, act_dim, init_gens, hp, layout, dtype)
        self.split = hasattr(self.critic, "parts")
        self.actor.to(self.device)
        self.critic.to(self.device)
        if hp.actor == "diffusion":  # the chain's step embeddings, a constant, before the copies and any compile
            self.actor.denoiser.step_embedding(self.actor.steps, self.K, dtype, self.device)
        self.actor_t = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_t = copy.deepcopy(self.critic).requires_grad_(False)
        pairs = [(self.critic_t, self.critic), (self.actor_t, self.actor)]
        critic_params = list(self.critic.parameters())
        self.critic2 = self.critic2_t = None
        if hp.twin_critic:  # TD3's second critic (its own initial weights, from the same init streams)
            self.critic2 = make_critic(self.K, obs_dim, act_dim, init_gens, hp, layout, dtype).to(self.device)
            self.critic2_t = copy.deepcopy(self.critic2).requires_grad_(False)
            pairs.append((self.critic2_t, self.critic2))
            critic_params += list(self.critic2.parameters())
        self.soft_update = SoftUpdate(*pairs)  # Eq. 29
        lrs = lrs or [(hp.actor_lr, hp.critic_lr)] * self.K
        self.actor_opt = BatchedAdam(self.actor.parameters(), [a for a, _ in lrs])
        self.critic_opt = BatchedAdam(critic_params, [c for _, c in lrs])
        self.gens = make_generators([s + 104729 for s in seeds], self.device)  # acting and training noise
        self._ones = torch.ones(self.K, dtype=dtype, device=self.device)  # d sum_k L_k / d L_k
        # Per-entry sigma of the noise perturbation: hp.beam_noise_scale on the beam entries (all but the last 2).
        self.noise_sigma = torch.full((act_dim,), hp.noise_sigma, dtype=dtype, device=self.device)
        if layout is not None and hp.beam_noise_scale != 1.0:
            self.noise_sigma[:-2] *= hp.beam_noise_scale
        self.compiled = hp.update == "compiled" if compiled is None else bool(compiled)
        if self.compiled:
            use_real_arithmetic(*(m for m in (self.critic, self.critic_t, self.critic2, self.critic2_t) if m is not None))
        # What the actor's loss reads: the critic, or (compiled, or the joint step, whose one backward
        # must give the critic no gradient from the actor's loss) a frozen view of it (nets.frozen_view).
        self._critic_pi = frozen_view(self.critic) if self.compiled or hp.joint_step else self.critic
        self._closs = Compiled(self._critic_loss, self.compiled, "GDMDDPG's critic loss")
        self._aloss = Compiled(self._actor_loss, self.compiled, "GDMDDPG's actor loss")
        self._jloss = Compiled(self._joint_loss, self.compiled, "GDMDDPG's joint loss")
        self._act = Compiled(self._act_core, self.compiled, "GDMDDPG's policy")
        self.n_updates = 0  # gradient steps taken (hp.policy_delay)
        self._last_actor_loss = torch.zeros(self.K, dtype=dtype, device=self.device)

    # -- policy -----------------------------------------------------------------------------------
    def _noise(self, B: int, gens=None) -> Tensor | None:
        """The diffusion chain's standard normals (K, G, B, A) from `gens` (default: the agent's); None for the MLP actor."""
        if self.hp.actor != "diffusion":
            return None
        return randn(gens or self.gens, (self.hp.diffusion_steps, B, self.act_dim), self.dtype, self.device)

    def _policy(self, actor, s: Tensor, gens=None, return_raw: bool = False, noise: Tensor | None = None) -> Tensor:
        """Actions (K, B, A) for states s (K, B, S); with ``return_raw`` also the pre-squash values. The
        diffusion chain uses `noise` (`_noise`), or draws its own from `gens` (default: the agent's)."""
        if self.hp.actor == "diffusion":
            return actor(s, self._noise(s.shape[1], gens) if noise is None else noise, return_raw=return_raw)
        return actor(s, return_raw=return_raw)

    def begin_evaluation(self) -> None:
        """Nothing to restart: evaluation noise comes from the `gens` passed to `act`."""

    @torch.no_grad()
    def act(self, obs: Tensor, explore: bool = True, gens=None) -> Tensor:
        """obs (K, S) -> actions (K, A) in [-1, 1]; with `explore`, the noise perturbation of Eq. 42.

        The diffusion actor is stochastic by design: its chain noise comes from `gens` (default: the
        agent's own streams; evaluation passes separate ones so that it does not shift training)."""
        noise = self._noise(1, gens)  # the chain's draws first, then the perturbation's
        eps = randn(self.gens, (self.act_dim,), self.dtype, self.device) if explore and self.hp.exploration_noise else None
        return self._act(obs, noise, eps)

    def _act_core(self, obs: Tensor, noise: Tensor | None, eps: Tensor | None) -> Tensor:
        """`act` on its draws: the policy's action, perturbed by sigma^ eps clipped to +-b (Eq. 42) if eps is given."""
        a = self._policy(self.actor, obs[:, None, :], noise=noise)[:, 0, :]
        if eps is not None:
            a = self.actor.head.perturb(a, (eps * self.noise_sigma).clamp(-self.hp.noise_clip, self.hp.noise_clip))
        return a

    # -- learning ---------------------------------------------------------------------------------
    def update(self, batch) -> dict[str, Tensor]:
        """One gradient step for every agent; returns per-agent losses (K,) and |TD errors| (K, B)."""
        s, B = batch.obs, batch.obs.shape[1]
        gamma = self.hp.gamma if batch.discount is None else batch.discount  # gamma^m for n-step batches
        noise_t, noise_pi = self._noise(B), self._noise(B)  # the target's chain, then the actor's
        if self.hp.joint_step and (self.n_updates + 1) % self.hp.policy_delay == 0:
            # hp.joint_step: both losses from the parameters before this update, one backward pass
            # (the actor's loss gives the critic no gradient: it reads a frozen view), then both steps.
            critic_loss, td, actor_loss = self._jloss(s, batch.act, batch.rew, batch.rew_beam, batch.next_obs,
                                                      batch.done, batch.weights, gamma, noise_t, noise_pi)
            step_together(critic_loss + actor_loss, self._ones, self.critic_opt, self.actor_opt)
            self.n_updates += 1
            self.soft_update(self.hp.tau)
            self._last_actor_loss = actor_loss.detach()
            return {"critic_loss": critic_loss.detach(), "actor_loss": self._last_actor_loss, "td": td}
        critic_loss, td = self._closs(s, batch.act, batch.rew, batch.rew_beam, batch.next_obs, batch.done,
                                      batch.weights, gamma, noise_t)
        self.critic_opt.zero_grad()
        critic_loss.backward(self._ones)  # = critic_loss.sum().backward(): every agent's own loss
        self.critic_opt.step()

        self.n_updates += 1
        if self.n_updates % self.hp.policy_delay == 0:  # every step unless delayed (TD3)
            actor_loss = self._aloss(s, noise_pi)
            self.actor_opt.zero_grad()
            actor_loss.backward(self._ones, inputs=self.actor_opt.params)
            self.actor_opt.step()
            self.soft_update(self.hp.tau)  # critic_t and actor_t
            self._last_actor_loss = actor_loss.detach()
        return {"critic_loss": critic_loss.detach(), "actor_loss": self._last_actor_loss, "td": td}

    def _critic_loss(self, s, a, r, r_beam, s2, d, w, gamma, noise_t, feats=None) -> tuple[Tensor, Tensor]:
        """(L_Q (K,), |TD error| (K, B) of the (first) total Q, for the PER priorities). `feats`: the
        (first) critic's `state_features` of s, if computed already (`_joint_loss`)."""
        critics = (self.critic,) if self.critic2 is None else (self.critic, self.critic2)
        with torch.no_grad():
            a2 = self._policy(self.actor_t, s2, noise=noise_t)
            q_next = self.critic_t(s2, a2)
            if self.critic2_t is not None:  # TD3's clipped double-Q target
                q_next = torch.minimum(q_next, self.critic2_t(s2, a2))
        critic_loss = 0.0
        if self.split:
            y = td_target(r - r_beam, gamma, d, q_next)
            for i, q in enumerate(critics):
                rb, c = q.parts(s, a, feats if i == 0 else None)
                if i == 0:
                    td = rb + c - (y + r_beam)
                critic_loss = critic_loss + (w * ((rb - r_beam).pow(2) + (c - y).pow(2))).mean(-1)
        else:
            y = td_target(r, gamma, d, q_next)
            for i, q in enumerate(critics):
                e = q(s, a) - y
                if i == 0:
                    td = e
                critic_loss = critic_loss + (w * e.pow(2)).mean(-1)
        return critic_loss, td.detach().abs()

    def _joint_loss(self, s, a, r, r_beam, s2, d, w, gamma, noise_t, noise_pi) -> tuple[Tensor, Tensor, Tensor]:
        """(L_Q, |TD error|, L_mu) of ``hp.joint_step``, from the same parameters; the critic's state
        features at s (its channel head's network output) serve both, detached in L_mu."""
        feats = self.critic.state_features(s) if self.split else None
        critic_loss, td = self._critic_loss(s, a, r, r_beam, s2, d, w, gamma, noise_t, feats)
        actor_loss = self._actor_loss(s, noise_pi, None if feats is None else feats.detach())
        return critic_loss, td, actor_loss

    def _actor_loss(self, s, noise_pi, feats=None) -> Tensor:
        """L_mu (K,): -mean_b Q(s_b, mu(s_b)) (+ the pre-squash penalty), through every denoising step."""
        a_pi, u = self._policy(self.actor, s, return_raw=True, noise=noise_pi)
        q_pi = self._critic_pi(s, a_pi) if feats is None else self._critic_pi(s, a_pi, feats)
        actor_loss = -q_pi.mean(-1)
        if self.hp.action_l2 > 0:
            actor_loss = actor_loss + self.hp.action_l2 * self.actor.head.penalty(u)
        return actor_loss

    # -- checkpoints ------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(), "critic": self.critic.state_dict(),
            "actor_t": self.actor_t.state_dict(), "critic_t": self.critic_t.state_dict(),
            "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
            "gens": [g.get_state() for g in self.gens], "n_updates": self.n_updates,
            "last_actor_loss": self._last_actor_loss.clone(),
            **({} if self.critic2 is None else {"critic2": self.critic2.state_dict(),
                                                 "critic2_t": self.critic2_t.state_dict()}),
        }

    def load_state_dict(self, d: dict) -> None:
        names = ("actor", "critic", "actor_t", "critic_t") + (() if self.critic2 is None else ("critic2", "critic2_t"))
        for name in names:
            getattr(self, name).load_state_dict(d[name])
        self.actor_opt.load_state_dict(d["actor_opt"])
        self.critic_opt.load_state_dict(d["critic_opt"])
        for g, st in zip(self.gens, d["gens"]):
            g.set_state(st.cpu())
        self.n_updates = int(d.get("n_updates", 0))  # checkpoints from before policy_delay: 0
        if "last_actor_loss" in d:
            self._last_actor_loss = d["last_actor_loss"].to(self._last_actor_loss)
