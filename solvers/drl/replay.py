"""Experience replay for K independent agents trained in lockstep: uniform, PER, ERE and RPER.

The K agents are independent learners (K seeds, or K scenarios) that step together: at every
environment step each agent adds exactly one transition to *its own* buffer, so all K buffers share
one size and one write pointer and live in one set of ``(K, capacity, ...)`` tensors. Sampling is
vectorised over the agents; agent ``k`` draws its uniforms from ``generators[k]`` only, so its
mini-batch does not depend on the other agents (a K-agent buffer gives agent ``k`` exactly what a
one-agent buffer with the same data and generator state gives).

Schemes (``ReplayConfig.scheme``), with the seed paper's equation numbers (Section IV-D, "RPER
Sampling Mechanism"):

* ``"uniform"``: indices uniform over the ``n`` stored transitions; weights 1.
* ``"ere"`` (Emphasizing Recent Experience, Wang & Ross 2019): at the u-th of U mini-batch updates of
  an update phase, sample uniformly from the newest ``F_u`` transitions, Eq. (43)::

      F_u = max(B_max * rho**(u * 1000 / U), F_min)          (capped at the current size n)

  weights 1.
* ``"per"`` (prioritized experience replay, Schaul et al. 2016): priorities (Eq. 44)
  ``p_i = |delta_i| + eps_p``, sampling probabilities over all n stored transitions (Eq. 45)::

      P_i = p_i**beta1 / sum_j p_j**beta1

  importance weights (Eq. 46) ``c_i = (1 / (n P_i))**beta2`` divided by their maximum over the
  sampled mini-batch. A new transition gets the largest priority seen so far (1.0 initially).
* ``"rper"`` (recent PER, the paper's mechanism): PER restricted to the newest ``F_u`` transitions:
  Eq. (45) with the sum over the window D_{F_u}, P_i = 0 outside it, and
  ``c_i = (1 / (F_u P_i))**beta2`` normalised by the batch maximum.

On the ``n`` in the weights: the paper's Eq. (46) writes ``1/B_max``; standard PER uses the number of
candidates N, and docs/model.md pins ``n = F_u`` (the window) for RPER. After the division by the batch
maximum the constant cancels, ``c_i / max_j c_j = (min_j P_j / P_i)**beta2``, so B_max, the stored
size and F_u all give the same normalised weights; we use the number of candidates (stored size for
PER, F_u for RPER) so that the un-normalised formula is the textbook one.

Implementation notes

* Sampling is inverse-CDF over the window: one ``torch.cumsum`` of the cached ``p**beta1`` per call
  (K x F_u, in float64 so that small priorities are not lost in a 1e5-term float32 running sum),
  then ``torch.searchsorted``. This is O(F_u) work per mini-batch instead of a sum tree's
  O(B log F_u), but it is a few vectorised kernels with no Python loop over the batch or the buffer
  (measured on one CPU thread, K = 16, F_u = 1e5, B = 128: about 5 ms per sample + priority update,
  against about 2 ms for uniform).
* ``size``/``ptr`` are Python ints and the window is computed on the host, so ``sample`` makes no
  host-device synchronisation. The running maximum priority is a (K,) device tensor.
* Slots are addressed physically (``idx`` in ``[0, capacity)``); the newest ``F`` transitions are the
  slots ``(ptr - F + j) mod capacity`` for ``j = 0..F-1``.
* Bitwise K-vs-1 equality of samples is tested on CPU (row-wise cumsum). On CUDA (not tested here)
  the scan kernel could round differently for different row counts; a sample could then differ only
  when its uniform lands within float64 rounding of a CDF boundary.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch import Tensor

SCHEMES = ("uniform", "per", "ere", "rper")


@dataclass
class ReplayConfig:
    scheme: str = "uniform"  # "uniform" | "per" | "ere" | "rper"
    capacity: int = 100_000  # B_max
    f_min: int = 3000  # F_min, Eq. (43)
    rho: float = 0.996  # ERE recency parameter rho, Eq. (43)
    beta1: float = 0.6  # PER priority exponent, Eq. (45)
    beta2_start: float = 0.4  # importance-weight exponent, Eq. (46), annealed linearly ...
    beta2_end: float = 1.0  # ... to beta2_end over training
    eps_p: float = 1e-6  # eps_p in p_i = |delta_i| + eps_p, Eq. (44)

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ValueError(f"scheme must be one of {SCHEMES}, got {self.scheme!r}")
        if self.capacity < 1 or self.f_min < 1:
            raise ValueError("capacity and f_min must be >= 1")
        if not 0.0 < self.rho <= 1.0:
            raise ValueError("rho must lie in (0, 1]")
        if self.beta1 < 0 or self.eps_p <= 0:
            raise ValueError("beta1 must be >= 0 and eps_p > 0")

    @property
    def prioritized(self) -> bool:
        return self.scheme in ("per", "rper")

    @property
    def recent(self) -> bool:
        return self.scheme in ("ere", "rper")


class Batch(NamedTuple):
    idx: Tensor  # (K, B) long, buffer slots (pass back to update_priorities)
    obs: Tensor  # (K, B, S)
    act: Tensor  # (K, B, A)
    rew: Tensor  # (K, B)
    next_obs: Tensor  # (K, B, S)
    done: Tensor  # (K, B)
    weights: Tensor  # (K, B) importance weights c_i / max c (ones for uniform / ere)
    rew_beam: Tensor  # (K, B) the part of rew that the beam sets (nets.SplitCritic); zeros if not given
    discount: Tensor | None = None  # (K, B) gamma^m of an n-step batch (rew is then the m-step return); None: gamma
    basis: Tensor | None = None  # (K, B, n_basis) the reward's terms before the weight (solvers.drl.relabel); None if not kept


class ReplayBuffer:
    """K lockstep circular buffers of capacity B_max, sampled by one of the four schemes."""

    def __init__(self, K: int, obs_dim: int, act_dim: int, cfg: ReplayConfig, device="cpu",
                 dtype=torch.float32, n_basis: int = 0):
        if K < 1:
            raise ValueError("K must be >= 1")
        self.K, self.obs_dim, self.act_dim, self.cfg = int(K), int(obs_dim), int(act_dim), cfg
        self.device, self.dtype = torch.device(device), dtype
        cap = cfg.capacity
        kw = dict(device=self.device, dtype=dtype)
        self.obs = torch.zeros(K, cap, obs_dim, **kw)
        self.act = torch.zeros(K, cap, act_dim, **kw)
        self.rew = torch.zeros(K, cap, **kw)
        self.next_obs = torch.zeros(K, cap, obs_dim, **kw)
        self.done = torch.zeros(K, cap, **kw)
        self.rew_beam = torch.zeros(K, cap, **kw)
        # The reward's terms before the weight, (K, cap, n_basis), kept only for zeta relabelling (n_basis > 0).
        self.basis = torch.zeros(K, cap, n_basis, **kw) if n_basis else None
        # Raw priorities p_i (Eq. 44); unused slots hold 0 and are never inside a window. prio_pow
        # caches p_i**beta1 in float64 (what Eq. 45 sums), kept in step with prio on every write,
        # so that sample() does nothing per call but the cumulative sum over the window.
        self.prio = torch.zeros(K, cap, **kw)
        self.prio_pow = torch.zeros(K, cap, device=self.device, dtype=torch.float64)
        self.max_prio = torch.ones(K, **kw)  # running max of p per agent; 1.0 initially
        self.ptr = 0  # next slot to write (the same for all agents)
        self._size = 0
        self._agents = torch.arange(K, device=self.device)

    # ------------------------------------------------------------------ storage
    @property
    def size(self) -> int:
        """Number of stored transitions per agent (the same for all K)."""
        return self._size

    def __len__(self) -> int:
        return self._size

    def _as(self, x, shape) -> Tensor:
        t = torch.as_tensor(np.asarray(x) if not isinstance(x, Tensor) else x)
        t = t.to(device=self.device, dtype=self.dtype)
        if tuple(t.shape) != shape:
            raise ValueError(f"expected shape {shape}, got {tuple(t.shape)}")
        return t

    def add(self, obs, act, rew, next_obs, done, rew_beam=None, basis=None) -> None:
        """Write one transition per agent at slot ``ptr`` (overwriting the oldest when full).

        Shapes (K, S), (K, A), (K,), (K, S), (K,) and (K,) for ``rew_beam`` (the beam's part of the
        reward, zeros if None), (K, n_basis) for ``basis`` (kept only by a buffer made with n_basis > 0);
        numpy arrays or tensors. The new transitions get the current maximum
        priority of their agent, so PER/RPER sample them soon.
        """
        K, S, A = self.K, self.obs_dim, self.act_dim
        p = self.ptr
        self.obs[:, p] = self._as(obs, (K, S))
        self.act[:, p] = self._as(act, (K, A))
        self.rew[:, p] = self._as(rew, (K,))
        self.next_obs[:, p] = self._as(next_obs, (K, S))
        self.done[:, p] = self._as(done, (K,))
        self.rew_beam[:, p] = 0.0 if rew_beam is None else self._as(rew_beam, (K,))
        if self.basis is not None:
            if basis is None:
                raise ValueError("this buffer keeps the reward's terms (n_basis > 0): pass basis")
            self.basis[:, p] = self._as(basis, (K, self.basis.shape[-1]))
        self.prio[:, p] = self.max_prio
        self.prio_pow[:, p] = self._pow(self.max_prio)
        self.ptr = (p + 1) % self.cfg.capacity
        self._size = min(self._size + 1, self.cfg.capacity)

    def _pow(self, p: Tensor) -> Tensor:
        return p.to(torch.float64).pow(self.cfg.beta1)

    # ----------------------------------------------------------------- sampling
    def window(self, u: int, U: int) -> int:
        """Number of candidate transitions F at the u-th of U updates.

        ERE / RPER, Eq. (43): ``F_u = max(floor(B_max * rho**(u * 1000 / U)), F_min)``, capped at the
        current size (the floor makes F_u an integer). uniform / PER: the current size.
        """
        n = self._size
        if not self.cfg.recent:
            return n
        if U < 1:
            raise ValueError("U must be >= 1")
        f = max(math.floor(self.cfg.capacity * self.cfg.rho ** (u * 1000.0 / U)), self.cfg.f_min)
        return min(f, n)

    def beta2(self, progress: float) -> float:
        """Importance exponent annealed linearly: beta2_start at progress 0, beta2_end at 1."""
        x = min(max(float(progress), 0.0), 1.0)
        return self.cfg.beta2_start + x * (self.cfg.beta2_end - self.cfg.beta2_start)

    def _window_start(self, F: int) -> int:
        # The newest F slots are (ptr - F + j) mod capacity, j = 0..F-1. When the window is the whole
        # full buffer any order will do, and starting at slot 0 keeps the slice contiguous.
        cap = self.cfg.capacity
        return 0 if F == cap else (self.ptr - F) % cap

    def _window_rows(self, t: Tensor, start: int, F: int) -> Tensor:
        """(K, F) slice of a (K, capacity) tensor over window slots start, start+1, ... (mod cap)."""
        end = start + F
        cap = self.cfg.capacity
        if end <= cap:
            return t[:, start:end]
        return torch.cat((t[:, start:], t[:, : end - cap]), dim=1)

    def sample(self, batch_size: int, generators: Sequence[torch.Generator], u: int = 1, U: int = 1,
               progress: float = 0.0, n_step: int = 1, gamma: float = 1.0) -> Batch:
        """Draw a (K, B) mini-batch; agent k uses only ``generators[k]``.

        ``u``/``U`` set the ERE/RPER window (Eq. 43), ``progress`` in [0, 1] the annealed beta2 of the
        PER/RPER importance weights (Eq. 46). Sampling is with replacement. With ``n_step`` > 1 the
        batch holds n-step returns (`_n_step`).
        """
        if self._size == 0:
            raise ValueError("cannot sample from an empty buffer")
        if len(generators) != self.K:
            raise ValueError(f"need one generator per agent ({self.K}), got {len(generators)}")
        B = int(batch_size)
        F = self.window(u, U)
        start = self._window_start(F)
        # One uniform per sample, per agent, from that agent's own stream.
        r = torch.stack([torch.rand(B, generator=g, device=self.device, dtype=torch.float64)
                         for g in generators])  # (K, B) in [0, 1)

        if self.cfg.prioritized:
            # Eq. (45) over the window: inverse CDF of p**beta1.
            pw = self._window_rows(self.prio_pow, start, F)  # (K, F) p**beta1, float64
            cdf = torch.cumsum(pw, dim=1)  # (K, F)
            total = cdf[:, -1:]  # (K, 1)
            j = torch.searchsorted(cdf, r * total, right=True).clamp_(max=F - 1)  # first cdf > target
            P = pw.gather(1, j) / total  # (K, B) sampling probabilities of the drawn items
            # Eq. (46) with n = F candidates, normalised by the batch maximum.
            c = (F * P).pow(-self.beta2(progress))
            weights = (c / c.amax(dim=1, keepdim=True)).to(self.dtype)
        else:
            j = (r * F).long().clamp_(max=F - 1)  # uniform over the window
            weights = torch.ones(self.K, B, device=self.device, dtype=self.dtype)

        idx = (j + start) % self.cfg.capacity  # (K, B) physical slots
        a = self._agents[:, None]
        basis = None if self.basis is None else self.basis[a, idx]
        if n_step > 1:
            if basis is not None:
                raise ValueError("the reward's terms are kept for one-step batches only (n_step = 1)")
            rew, last, discount = self._n_step(idx, int(n_step), float(gamma))
            return Batch(idx=idx, obs=self.obs[a, idx], act=self.act[a, idx], rew=rew,
                         next_obs=self.next_obs[a, last], done=self.done[a, last], weights=weights,
                         rew_beam=self.rew_beam[a, idx], discount=discount)
        return Batch(idx=idx, obs=self.obs[a, idx], act=self.act[a, idx], rew=self.rew[a, idx],
                     next_obs=self.next_obs[a, idx], done=self.done[a, idx], weights=weights,
                     rew_beam=self.rew_beam[a, idx], basis=basis)

    def _n_step(self, idx: Tensor, n: int, gamma: float) -> tuple[Tensor, Tensor, Tensor]:
        """n-step returns from slots ``idx`` (K, B): (R, last, gamma^m) with

            R = sum_{j < m} gamma^j r_{i+j},   target = R + gamma^m (1 - done_last) Q'(s'_last, mu'(s'_last)),

        m <= n the steps up to and including the first terminal one, and never past the newest stored
        transition (transitions of one agent are stored in the order they happened, one per slot)."""
        cap = self.cfg.capacity
        a = self._agents[:, None]
        age = (self.ptr - 1 - idx) % cap  # 0 for the newest transition
        R = torch.zeros(idx.shape, device=self.device, dtype=self.dtype)
        disc = torch.ones_like(R)
        alive = torch.ones(idx.shape, device=self.device, dtype=torch.bool)
        last = idx.clone()
        for j in range(n):
            ij = (idx + j) % cap
            valid = alive & (age >= j)
            R = R + torch.where(valid, disc * self.rew[a, ij], 0.0)
            last = torch.where(valid, ij, last)
            disc = torch.where(valid, disc * gamma, disc)
            alive = valid & (self.done[a, ij] == 0)
        return R, last, disc

    def update_priorities(self, idx: Tensor, td_error: Tensor) -> None:
        """Set ``p_i = |delta_i| + eps_p`` (Eq. 44) at the sampled slots; no-op for uniform / ere.

        ``idx`` and ``td_error`` are (K, B). If a slot occurs twice in one agent's batch, one of its
        (identical, for the same parameters) TD errors is kept. Also raises the running max priority.
        """
        if not self.cfg.prioritized:
            return
        idx = torch.as_tensor(idx, device=self.device).long()
        p = torch.as_tensor(td_error, device=self.device).detach().to(self.dtype).abs() + self.cfg.eps_p
        if idx.ndim != 2 or idx.shape[0] != self.K or p.shape != idx.shape:
            raise ValueError(f"idx and td_error must both be (K={self.K}, B)")
        self.prio.scatter_(1, idx, p)
        self.prio_pow.scatter_(1, idx, self._pow(p))
        self.max_prio = torch.maximum(self.max_prio, p.amax(dim=1))

    # -------------------------------------------------------------- checkpoints
    def state_dict(self) -> dict:
        """Stored data, priorities, running max priority, ptr, size (tensors cloned)."""
        return {
            "config": asdict(self.cfg), "K": self.K, "obs_dim": self.obs_dim, "act_dim": self.act_dim,
            "obs": self.obs.clone(), "act": self.act.clone(), "rew": self.rew.clone(),
            "next_obs": self.next_obs.clone(), "done": self.done.clone(), "rew_beam": self.rew_beam.clone(),
            "prio": self.prio.clone(), **({} if self.basis is None else {"basis": self.basis.clone()}),
            "max_prio": self.max_prio.clone(), "ptr": self.ptr, "size": self._size,
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore a ``state_dict`` (onto this buffer's device and dtype); shapes must match."""
        if (d["K"], d["obs_dim"], d["act_dim"], d["config"]["capacity"]) != (
                self.K, self.obs_dim, self.act_dim, self.cfg.capacity):
            raise ValueError("state_dict does not match this buffer's K, obs_dim, act_dim, capacity")
        for name in ("obs", "act", "rew", "next_obs", "done", "rew_beam", "prio", "max_prio"):
            getattr(self, name).copy_(torch.as_tensor(d[name]))
        if self.basis is not None:
            if "basis" not in d:
                raise ValueError("state_dict holds no reward terms (basis) for this buffer's zeta relabelling")
            self.basis.copy_(torch.as_tensor(d["basis"]))
        self.prio_pow.copy_(self._pow(self.prio))
        self.ptr, self._size = int(d["ptr"]), int(d["size"])
