"""Pieces shared by the DRL agents: hyperparameters, per-agent random streams, soft updates."""

from __future__ import annotations

import ast
import dataclasses
import difflib
import functools
import inspect
import re
import textwrap
import typing
from dataclasses import dataclass
from typing import Any, Literal, Mapping, Sequence

import torch
from torch import Tensor, nn

from moisac.scenario import ConfigError, coerce  # one type checker for every config in the project

__all__ = ["load_error", "HParams", "KEYLESS_HP", "COMPILE_MIN_UPDATES", "hp_docs", "format_hp_help", "make_generators", "randn", "td_target", "soft_update", "SoftUpdate",
           "resolve_dtype"]


KEYLESS_HP = ("update",)  # HParams fields that set how the numbers are computed, not which: no key holds them
COMPILE_MIN_UPDATES = 20_000  # update = "auto" compiles from this many gradient steps per job


@dataclass(frozen=True)
class HParams:
    """Hyperparameters of every DRL method. Paper values where it gives them (Table I, Sec. V-A);
    the rest are **(choice)** defaults, each overridable (``--hp name=value``).

    Each field's docstring (the string under it) is its help text: `hp_docs`, `format_hp_help`
    (``moisac train --list-hp``) and the error for an unknown name read them."""

    algo: Literal["gdmddpg", "sac"] = "gdmddpg"
    """The agent class; the presets set the switches below."""
    actor: Literal["diffusion", "mlp"] = "diffusion"
    """GDMDDPG switch: the diffusion (GDM) or the MLP actor."""
    exploration_noise: bool = True
    """GDMDDPG switch: the TD3-style noise perturbation of the actions (Eq. 42)."""
    replay: Literal["uniform", "per", "ere", "rper"] = "rper"
    """GDMDDPG switch: the replay sampling scheme."""
    actor_lr: float = 5e-4
    """The actor's learning rate (the best of Fig. 4(a))."""
    critic_lr: float = 5e-4
    """The critic's learning rate."""
    gamma: float = 0.99
    """The discount factor."""
    tau: float = 0.005
    """The soft target update's epsilon (Eq. 29)."""
    batch_size: int = 128
    """B, the transitions per gradient step."""
    buffer_size: int = 100_000
    """B_max, the replay buffer's capacity."""
    hidden: int = 256
    """The width of the denoiser, the MLP actor and the critic (choice for the denoiser)."""
    diffusion_steps: int = 5
    """(choice) G, the steps of the diffusion actor's reverse chain."""
    schedule: Literal["vp", "linear", "cosine"] = "vp"
    """The diffusion noise schedule."""
    clip_denoised: bool = True
    """(choice) Clip the x_0 estimate inside each reverse step, as the reference GDM implementation does
    (see diffusion.reverse_chain); False is docs/model.md's literal Eq. 39, which with the VP schedule
    saturates ~94% of the untrained actor's outputs at +-1, where the clip has no gradient."""
    noise_sigma: float = 0.2
    """(choice) sigma^ of the noise perturbation (Eq. 42)."""
    noise_clip: float = 0.5
    """(choice) b, the clip of the noise perturbation (Eq. 42)."""
    beam_noise_scale: float = 1.0
    """(choice) The noise perturbation's sigma on the beam entries (W, theta) is beam_noise_scale *
    noise_sigma; the speed and yaw keep noise_sigma. 1 is the paper (one sigma for every entry)."""
    f_min: int = 3000
    """RPER's F_min, the smallest window of recent transitions sampled from (Eq. 43, Table I)."""
    rho: float = 0.996
    """The recency rho of ERE and RPER, how fast the sampled window shrinks (Eq. 43, docs/model.md)."""
    beta1: float = 0.6
    """The priority exponent of PER and RPER (Eq. 45)."""
    beta2_start: float = 0.4
    """The importance-weight exponent at the start of training (Eq. 46), annealed linearly to beta2_end."""
    beta2_end: float = 1.0
    """The importance-weight exponent at the end of training (Eq. 46)."""
    learning_starts: int = 1000
    """(choice) Transitions collected with uniform random actions before the first update."""
    updates_per_step: int = 1
    """Gradient steps per slot (one, as the paper)."""
    policy_delay: int = 1
    """The actor's step (and the soft target update) runs every policy_delay-th gradient step, as TD3's
    delayed policy updates (Fujimoto et al. 2018); the critic steps every time. 1 is the paper."""
    joint_step: bool = False
    """Both losses from the same parameters, as one graph with one backward pass: the actor's step reads
    the Q network as it was before its own step of the same update (the paper's Algorithm 1, and TD3, read
    it after), and what of Q depends on the state alone (the channel beam head's network output at s) is
    computed once for both losses. Fewer FLOPs and one compiled call instead of two per gradient step;
    different numbers, so it enters the cache key. False is the paper's order."""
    sac_init_alpha: float = 1.0
    """(choice) SAC's initial temperature, learned towards the target entropy -A."""
    alpha_lr: float = 5e-4
    """SAC's temperature learning rate."""
    zeta_alpha: float = 1.0
    """(choice) Weight-conditioned training (TrainSpec.conditioning = "zeta"): each episode's zeta is drawn
    from Dirichlet(zeta_alpha, zeta_alpha, zeta_alpha); 1 is uniform on the simplex, < 1 favours its
    corners."""
    zeta_relabel: float = 0.0
    """Weight-conditioned training (beyond the paper): the fraction of each replay batch whose weight is
    redrawn from Dirichlet(zeta_alpha) at sampling time, in s and s' alike, with the reward recomputed
    from the stored terms, r = sum_i zeta_i eta_i v_i - PV violation (Eq. 24; `solvers.drl.relabel`).
    Exact, because no weight moves the UAV or the channel; every transition then trains the critic at
    many weights (as CAPQL and Envelope Q-learning sample their update weights). 0: the episode's own
    weight only."""
    # -- how the learners cope with this task (docs/drl.md); the paper's form is the first value of each --
    critic: Literal["mlp", "split"] = "split"
    """(choice) The critic's structure: "mlp" is the paper's one network Q(s, a); "split" is
    Q = r^(s, a) + C(s, speed, yaw), exact because the beam never moves the UAV (nets.SplitCritic)."""
    critic_input: Literal["raw", "decoded"] = "decoded"
    """(choice) What the critic sees of the action: "raw" entries (the paper) or "decoded" ones,
    W / ||W||_F and cos / sin of every phase and of the yaw (nets.ActionFeatures)."""
    critic_layer_norm: bool = False
    """LayerNorm on the critic's hidden layers."""
    n_step: int = 1
    """n-step TD targets (replay.ReplayBuffer._n_step); 1 is the paper's one-step target."""
    twin_critic: bool = False
    """GDMDDPG / DDPG: TD3's clipped double-Q (Fujimoto et al. 2018): a second critic, both regress on
    y = r + gamma (1 - done) min(Q1', Q2')(s', mu'(s')), the actor follows Q1. False is the paper's one
    critic. (SAC always has twin critics.)"""
    beam_head: Literal["mlp", "channel"] = "mlp"
    """The split critic's beam head r^(s, a): "mlp" on the decoded action, or "channel", the beam reward's
    own form (Eqs. 11, 14, 17) on channels a network learns from the state (nets.ChannelBeamHead): no
    geometry is given, only the form of the reward. (choice) The presets of DDPG, SAC and every GDMDDPG
    variant with a beam set "channel"; the flight-only hybrids keep "mlp". With critic = "mlp" (the paper's
    one critic, which has no beam head) it is "mlp" whatever is asked (`with_overrides`)."""
    beam_weights: Literal["learned", "zeta"] = "learned"
    """The channel beam head's reward weights: "learned", alpha_R(s) and alpha_G(s) from the state, or
    "zeta" (beyond the paper, for a weight-conditioned agent, TrainSpec.conditioning = "zeta"): the
    weights the state shows multiply them, alpha_R = zeta1 softplus(.), alpha_G = zeta2 0.1 softplus(.),
    the beam reward's own weights (zeta1 eta1 R + zeta2 eta2 G') given instead of learned (issue 37:
    the learned ones did not follow the weight, docs/results/pareto.md)."""
    actor_out: Literal["box", "structured"] = "structured"
    """(choice) How a deterministic actor's output becomes an action: "box" (the paper: tanh for the MLP
    actor, the final clip for the diffusion chain) or "structured" (the beam's direction, phases and
    yaw wrapped modulo their period, the speed boxed; nets.ActionHead). SAC keeps its tanh."""
    action_l2: float = 0.0
    """Weight of a penalty action_l2 * mean(u^2) on the actor's pre-squash output u where a box bounds
    it (the MLP actor's pre-tanh values, the diffusion chain's excess beyond +-1); 0 is the paper."""
    eps_squash: Literal["tanh", "none"] = "none"
    """(choice) The diffusion actor's nonlinearity on the predicted eps: "tanh" is the paper's Eq. 39;
    "none" as GDMOPT and Diffusion-QL (a bounded eps cannot cancel the chain's noise, so the actor
    stays noisy and saturates; x_0 is still clipped inside the chain with clip_denoised)."""

    update: Literal["auto", "compiled", "eager"] = "auto"
    """(choice) How a gradient step is computed; every path gives the same numbers to float rounding, so
    runs and their cache keys do not depend on it (as on the device). "eager" is the baseline: op by op
    through autograd, the channel beam head in complex arithmetic. "compiled": the critic's and the
    actor's losses each one `torch.compile` graph (forward and backward fused by the compiler), the
    channel head in real arithmetic, the actor's step reading the critic through a frozen view (no
    critic weight gradients). "auto" is "compiled" for a job of at least COMPILE_MIN_UPDATES gradient
    steps, where its one-off compile (10-30 s) pays, else "eager"; a compile that fails falls back to
    "eager" with a warning."""

    def with_overrides(self, d: Mapping[str, Any], prefix: str = "hp") -> "HParams":
        hints = typing.get_type_hints(HParams)
        vals = {}
        for k, v in d.items():
            if k not in hints:
                raise ConfigError(f"{prefix}.{k}", v, _unknown_name(k))
            vals[k] = coerce(f"{prefix}.{k}", v, hints[k])
        out = dataclasses.replace(self, **vals)
        if out.critic != "split" and out.beam_head != "mlp":  # the beam head is the split critic's
            out = dataclasses.replace(out, beam_head="mlp")
        out.validate(prefix)
        return out

    def validate(self, prefix: str = "hp") -> None:
        pos = ["actor_lr", "critic_lr", "alpha_lr", "batch_size", "buffer_size", "hidden", "diffusion_steps",
               "f_min", "updates_per_step", "policy_delay", "sac_init_alpha", "zeta_alpha", "n_step"]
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
        if not 0 <= self.zeta_relabel <= 1:
            raise ConfigError(f"{prefix}.zeta_relabel", self.zeta_relabel, "a fraction in [0, 1]")


@functools.lru_cache(maxsize=None)
def hp_docs() -> dict[str, str]:
    """{field name: its docstring, on one line} for every `HParams` field, in declaration order."""
    docs, name = {}, None
    for node in ast.parse(textwrap.dedent(inspect.getsource(HParams))).body[0].body:
        if isinstance(node, ast.AnnAssign):
            name = node.target.id
        elif name and isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant):
            docs[name], name = " ".join(str(node.value.value).split()), None
        else:
            name = None
    return {f.name: docs.get(f.name, "") for f in dataclasses.fields(HParams)}


def _type_name(t: Any) -> str:
    if typing.get_origin(t) is Literal:
        return "|".join(str(a) for a in typing.get_args(t))
    return getattr(t, "__name__", str(t))


def format_hp_help(width: int = 100) -> str:
    """A table of every hyperparameter: name, type, default and its docstring (wrapped to `width`)."""
    hints, docs = typing.get_type_hints(HParams), hp_docs()
    rows = [(f.name, _type_name(hints[f.name]), repr(f.default)) for f in dataclasses.fields(HParams)]
    w = [max(len(r[i]) for r in rows + [("name", "type", "default")]) for i in range(3)]
    indent = sum(w) + 6
    lines = [f"{'name':<{w[0]}}  {'type':<{w[1]}}  {'default':<{w[2]}}  meaning", "-" * width]
    for name, typ, default in rows:
        doc = textwrap.wrap(docs[name], max(width - indent, 30)) or [""]
        lines.append(f"{name:<{w[0]}}  {typ:<{w[1]}}  {default:<{w[2]}}  {doc[0]}")
        lines += [" " * indent + d for d in doc[1:]]
    return "\n".join(lines)


def _short(doc: str, n: int = 80) -> str:
    """The first sentence of a field's doc, without its "(choice)" mark, at most `n` characters."""
    first = re.split(r"\.\s+(?=[A-Z\"(])", doc.removeprefix("(choice) "))[0].rstrip(".")
    return first if len(first) <= n else first[: n - 3].rstrip() + "..."


def _unknown_name(name: str) -> str:
    """What ConfigError says it expected instead of the unknown hyperparameter `name`."""
    docs = hp_docs()
    close = difflib.get_close_matches(name, list(docs), n=2, cutoff=0.7)
    more = "`moisac train --list-hp` lists every one with its type, default and meaning"
    if close:
        maybe = " or ".join(f"{c} ({_short(docs[c])})" for c in close)
        return f"a hyperparameter name: did you mean {maybe}? ({more})"
    return f"one of the hyperparameters {', '.join(docs)} ({more})"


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


def td_target(r: Tensor, gamma: float | Tensor, d: Tensor, q_next: Tensor) -> Tensor:
    """y = r + gamma (1 - d) q_next (Eq. 26); `gamma` a float, or a (K, B) tensor gamma^m of n-step batches.
    With a float gamma it is one fused multiply-add after (1 - d)."""
    if isinstance(gamma, Tensor):
        return r + gamma * (1.0 - d) * q_next
    return torch.addcmul(r, 1.0 - d, q_next, value=gamma)


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """theta' <- tau theta + (1 - tau) theta' (Eq. 29)."""
    tp, sp = list(target.parameters()), list(source.parameters())
    torch._foreach_lerp_(tp, sp, tau)


class SoftUpdate:
    """`soft_update` of several (target, source) module pairs as one multi-tensor call, on parameter
    lists gathered once (a module's parameters are updated in place, never replaced)."""

    def __init__(self, *pairs: tuple[nn.Module, nn.Module]):
        self.targets = [p for t, _ in pairs for p in t.parameters()]
        self.sources = [p for _, s in pairs for p in s.parameters()]
        if len(self.targets) != len(self.sources):
            raise ValueError("a target and its source must have the same parameters")

    @torch.no_grad()
    def __call__(self, tau: float) -> None:
        torch._foreach_lerp_(self.targets, self.sources, tau)


class Compiled:
    """``fn`` under `torch.compile` (one graph, shapes fixed), or as it is when ``enabled`` is False.

    ``fn`` must be a pure function of its tensor arguments and of module state (a loss): if compiling
    fails (no C++ compiler, an unsupported op) the first call runs it eagerly instead, warns once, and
    every later call stays eager, with the same numbers to float rounding."""

    RECOMPILE_LIMIT = 256  # graphs of one function (one per agent object and input shape) before dynamo gives up
    backend = "inductor"  # torch.compile's backend (tests use "aot_eager" where inductor's C++ build adds nothing)

    def __init__(self, fn, enabled: bool, name: str):
        self.fn, self.name = fn, name
        self.compiled = torch.compile(fn, dynamic=False, backend=self.backend) if enabled else None
        if enabled:
            # Every agent built in one process (a runner worker's jobs, a benchmark) compiles its own
            # graphs of the same code: raise dynamo's per-code limit of 8 past which it falls back to eager.
            import torch._dynamo as dynamo

            cfg = dynamo.config
            for limit in ("recompile_limit", "cache_size_limit", "accumulated_recompile_limit"):
                if hasattr(cfg, limit):
                    setattr(cfg, limit, max(getattr(cfg, limit), self.RECOMPILE_LIMIT * (4 if "accumulated" in limit else 1)))
            # torch's compiler warns of its own deprecated internals: nothing a user can act on
            import warnings

            warnings.filterwarnings("ignore", message=r".*torch\._prims_common\.check", category=FutureWarning)

    def __call__(self, *args):
        if self.compiled is None:
            return self.fn(*args)
        try:
            return self.compiled(*args)
        except Exception as e:  # noqa: BLE001 - any compiler failure: the eager function is the same function
            import warnings

            warnings.warn(f"torch.compile of {self.name} failed ({type(e).__name__}: {str(e).splitlines()[0][:200]}); "
                          f"running it eagerly (hp update=eager gives the same numbers)", RuntimeWarning, stacklevel=2)
            self.compiled = None
            return self.fn(*args)


def load_error(e: BaseException, torch_file: bool = True) -> str:
    """Why a file did not load, in one line: torch.load's own words for a corrupt or truncated file (a
    paragraph on `weights_only`, or "Invalid argument") miss the point, so it is named by its type."""
    text = " ".join(str(e).split())
    why = ("missing" if isinstance(e, FileNotFoundError) else "permission denied" if isinstance(e, PermissionError)
           else "truncated, corrupt or not a file torch.save wrote" if torch_file else text[:160])
    return why if isinstance(e, (FileNotFoundError, PermissionError)) else f"{type(e).__name__}: {why}"
