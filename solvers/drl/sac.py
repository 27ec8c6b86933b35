"""Soft actor-critic (Haarnoja et al. 2018, with the learned temperature of the 2018 follow-up),
for K agents trained as one computation. Twin critics, squashed Gaussian policy, target entropy -A.

Per update (all agents at once):
    a'       ~ pi(s'),  y = r + gamma (1 - done) (min_j Q'_j(s', a') - alpha log pi(a'|s'))
    L_Q      = sum_j mean_b c_b (Q_j(s_b, a_b) - y_b)^2
    L_pi     = mean_b (alpha log pi(a~|s) - min_j Q_j(s, a~)),  a~ ~ pi(s) reparameterised
    L_alpha  = -mean_b log_alpha (log pi(a~|s) + target_entropy)

`update` reads as those lines: `_critic_loss`, the critics' Adam step, `_actor_loss`, the actor's, the
temperature's, the soft update (with ``hp.joint_step``: both losses from the same parameters in
`_joint_loss`, one backward pass, the three steps, the soft update). With ``compiled`` (``HParams.update``) the two losses run as
`torch.compile` graphs and the actor's loss reads the critics through frozen views.
"""

from __future__ import annotations

import copy
from typing import Sequence

import torch
from torch import Tensor

from .common import Compiled, HParams, SoftUpdate, make_generators, randn, td_target
from .nets import GaussianActor, frozen_view, make_critic, use_real_arithmetic
from .optim import BatchedAdam, step_together

__all__ = ["SAC"]


class SAC:
    """K independent SAC agents; agent k draws only from its own generators (seeded by seeds[k])."""

    learns = True  # a `solvers.drl.agent.Agent` that learns

    def __init__(self, obs_dim: int, act_dim: int, hp: HParams, seeds: Sequence[int],
                 lrs: Sequence[tuple[float, float]] | None = None, device="cpu", dtype=torch.float32, schedules=None,
                 layout: tuple[int, int, int] | None = None, compiled: bool | None = None):
        self.hp, self.K, self.obs_dim, self.act_dim = hp, len(seeds), obs_dim, act_dim
        self.device, self.dtype = torch.device(device), dtype
        init_gens = make_generators(seeds)
        self.actor = GaussianActor(self.K, obs_dim, act_dim, init_gens, hp.hidden, dtype).to(self.device)
        self.q1 = make_critic(self.K, obs_dim, act_dim, init_gens, hp, layout, dtype).to(self.device)
        self.q2 = make_critic(self.K, obs_dim, act_dim, init_gens, hp, layout, dtype).to(self.device)
        self.split = hasattr(self.q1, "parts")
        self.q1_t = copy.deepcopy(self.q1).requires_grad_(False)
        self.q2_t = copy.deepcopy(self.q2).requires_grad_(False)
        self.soft_update = SoftUpdate((self.q1_t, self.q1), (self.q2_t, self.q2))
        self.log_alpha = torch.nn.Parameter(torch.full((self.K,), float(torch.log(torch.tensor(hp.sac_init_alpha))),
                                                       dtype=dtype, device=self.device))
        self.target_entropy = -float(act_dim)
        lrs = lrs or [(hp.actor_lr, hp.critic_lr)] * self.K
        self.actor_opt = BatchedAdam(self.actor.parameters(), [a for a, _ in lrs])
        self.critic_opt = BatchedAdam([*self.q1.parameters(), *self.q2.parameters()], [c for _, c in lrs])
        self.alpha_opt = BatchedAdam([self.log_alpha], [hp.alpha_lr] * self.K)
        self.gens = make_generators([s + 104729 for s in seeds], self.device)
        self._ones = torch.ones(self.K, dtype=dtype, device=self.device)  # d sum_k L_k / d L_k
        self.compiled = hp.update == "compiled" if compiled is None else bool(compiled)
        self._q_pi = (self.q1, self.q2)  # what the actor's loss reads: the critics, or frozen views of them
        if self.compiled:
            use_real_arithmetic(self.q1, self.q2, self.q1_t, self.q2_t)
        if self.compiled or hp.joint_step:  # (the joint step's one backward: no critic gradient from L_pi)
            self._q_pi = (frozen_view(self.q1), frozen_view(self.q2))
        self._closs = Compiled(self._critic_loss, self.compiled, "SAC's critic loss")
        self._aloss = Compiled(self._actor_loss, self.compiled, "SAC's actor loss")
        self._jloss = Compiled(self._joint_loss, self.compiled, "SAC's joint loss")
        self._act = Compiled(self._act_core, self.compiled, "SAC's policy")
        self.n_updates = 0  # gradient steps taken (hp.policy_delay)
        self._last_actor_loss = torch.zeros(self.K, dtype=dtype, device=self.device)

    def _xi(self, B: int, gens=None) -> Tensor:
        return randn(gens or self.gens, (B, self.act_dim), self.dtype, self.device)

    def begin_evaluation(self) -> None:
        """Nothing to restart: evaluation noise comes from the `gens` passed to `act`."""

    @torch.no_grad()
    def act(self, obs: Tensor, explore: bool = True, gens=None) -> Tensor:
        """Sample from the policy when exploring; its mean (tanh mu) otherwise."""
        return self._act(obs, self._xi(1, gens) if explore else None)

    def _act_core(self, obs: Tensor, xi: Tensor | None) -> Tensor:
        a, _ = self.actor(obs[:, None, :], xi)
        return a[:, 0, :]

    def update(self, batch) -> dict[str, Tensor]:
        s, B = batch.obs, batch.obs.shape[1]
        gamma = self.hp.gamma if batch.discount is None else batch.discount  # gamma^m for n-step batches
        alpha = self.log_alpha.detach().exp()[:, None]
        xi_t, xi_pi = self._xi(B), self._xi(B)  # the target's draw, then the actor's
        if self.hp.joint_step and (self.n_updates + 1) % self.hp.policy_delay == 0:
            # hp.joint_step: the critics' and the actor's losses from the same parameters, one backward
            critic_loss, td, actor_loss, logp = self._jloss(s, batch.act, batch.rew, batch.rew_beam, batch.next_obs,
                                                            batch.done, batch.weights, gamma, xi_t, xi_pi, alpha)
            step_together(critic_loss + actor_loss, self._ones, self.critic_opt, self.actor_opt)
            self.n_updates += 1
            self._alpha_step(logp)
            self._last_actor_loss = actor_loss.detach()
            self.soft_update(self.hp.tau)
            return {"critic_loss": critic_loss.detach(), "actor_loss": self._last_actor_loss, "td": td,
                    "alpha": alpha[:, 0]}
        critic_loss, td = self._closs(s, batch.act, batch.rew, batch.rew_beam, batch.next_obs, batch.done,
                                      batch.weights, gamma, xi_t, alpha)
        self.critic_opt.zero_grad()
        critic_loss.backward(self._ones)  # = critic_loss.sum().backward(): every agent's own loss
        self.critic_opt.step()

        self.n_updates += 1
        if self.n_updates % self.hp.policy_delay == 0:  # the actor and the temperature, unless delayed
            actor_loss, logp = self._aloss(s, xi_pi, alpha)
            self.actor_opt.zero_grad()
            actor_loss.backward(self._ones, inputs=self.actor_opt.params)
            self.actor_opt.step()

            self._alpha_step(logp)
            self._last_actor_loss = actor_loss.detach()

        self.soft_update(self.hp.tau)  # q1_t and q2_t
        return {"critic_loss": critic_loss.detach(), "actor_loss": self._last_actor_loss, "td": td,
                "alpha": alpha[:, 0]}

    def _alpha_step(self, logp: Tensor) -> None:
        """The temperature's Adam step. L_alpha = -mean_b log_alpha (log pi + target_entropy) is linear in
        log_alpha: its gradient, -mean_b (log pi + target_entropy), is set directly (what backward() would
        give, to rounding)."""
        self.alpha_opt.zero_grad()
        self.log_alpha.grad = -(logp.detach() + self.target_entropy).mean(-1)
        self.alpha_opt.step()

    def _joint_loss(self, s, a, r, r_beam, s2, d, w, gamma, xi_t, xi_pi, alpha):
        """(L_Q, |TD error|, L_pi, log pi) of ``hp.joint_step`` from the same parameters; each critic's
        state features at s serve both losses (detached in L_pi)."""
        f1, f2 = (self.q1.state_features(s), self.q2.state_features(s)) if self.split else (None, None)
        critic_loss, td = self._critic_loss(s, a, r, r_beam, s2, d, w, gamma, xi_t, alpha, (f1, f2))
        detached = None if f1 is None else (f1.detach(), f2.detach())
        actor_loss, logp = self._actor_loss(s, xi_pi, alpha, detached)
        return critic_loss, td, actor_loss, logp

    def _critic_loss(self, s, a, r, r_beam, s2, d, w, gamma, xi_t, alpha, feats=(None, None)) -> tuple[Tensor, Tensor]:
        """(L_Q (K,), the mean |TD error| of the two critics (K, B), for the PER priorities). `feats`:
        the critics' `state_features` of s, if computed already (`_joint_loss`)."""
        with torch.no_grad():
            a2, logp2 = self.actor(s2, xi_t)
            q_next = torch.minimum(self.q1_t(s2, a2), self.q2_t(s2, a2)) - alpha * logp2
        if self.split:  # nets.SplitCritic: the beam head regresses on r_beam, the flight head does TD
            y = td_target(r - r_beam, gamma, d, q_next)
            (rb1, c1), (rb2, c2) = self.q1.parts(s, a, feats[0]), self.q2.parts(s, a, feats[1])
            td1, td2 = rb1 + c1 - (y + r_beam), rb2 + c2 - (y + r_beam)
            critic_loss = ((w * ((rb1 - r_beam).pow(2) + (c1 - y).pow(2))).mean(-1)
                           + (w * ((rb2 - r_beam).pow(2) + (c2 - y).pow(2))).mean(-1))
        else:
            y = td_target(r, gamma, d, q_next)
            td1, td2 = self.q1(s, a) - y, self.q2(s, a) - y
            critic_loss = (w * td1.pow(2)).mean(-1) + (w * td2.pow(2)).mean(-1)
        return critic_loss, 0.5 * (td1.detach().abs() + td2.detach().abs())

    def _actor_loss(self, s, xi_pi, alpha, feats=None) -> tuple[Tensor, Tensor]:
        """(L_pi (K,), log pi (K, B) of the reparameterised actions); `feats` the critics' state features
        of s, if computed already."""
        a_pi, logp = self.actor(s, xi_pi)
        q1, q2 = self._q_pi
        if feats is None:
            q_pi = torch.minimum(q1(s, a_pi), q2(s, a_pi))
        else:
            q_pi = torch.minimum(q1(s, a_pi, feats[0]), q2(s, a_pi, feats[1]))
        return (alpha * logp - q_pi).mean(-1), logp

    def state_dict(self) -> dict:
        return {
            "actor": self.actor.state_dict(), "q1": self.q1.state_dict(), "q2": self.q2.state_dict(),
            "q1_t": self.q1_t.state_dict(), "q2_t": self.q2_t.state_dict(), "log_alpha": self.log_alpha.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(), "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(), "gens": [g.get_state() for g in self.gens],
            "n_updates": self.n_updates, "last_actor_loss": self._last_actor_loss.clone(),
        }

    def load_state_dict(self, d: dict) -> None:
        for name in ("actor", "q1", "q2", "q1_t", "q2_t"):
            getattr(self, name).load_state_dict(d[name])
        with torch.no_grad():
            self.log_alpha.copy_(d["log_alpha"])
        for name in ("actor_opt", "critic_opt", "alpha_opt"):
            getattr(self, name).load_state_dict(d[name])
        for g, st in zip(self.gens, d["gens"]):
            g.set_state(st.cpu())
        self.n_updates = int(d.get("n_updates", 0))  # checkpoints from before policy_delay: 0
        if "last_actor_loss" in d:
            self._last_actor_loss = d["last_actor_loss"].to(self._last_actor_loss)
