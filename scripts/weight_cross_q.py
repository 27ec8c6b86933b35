"""Does a weight-conditioned agent's actor answer its own critic's weight? (issue 37 diagnosis)

    .venv/bin/python scripts/weight_cross_q.py RUN_DIR [--states 512] [--seed 0]

RUN_DIR is a trained `gdmddpg-cond` run with its checkpoint (the critic is not in a policy export). From
each agent's replay buffer, `--states` stored states s are drawn; for each corner weight z_i
((1, 0, 0), (0, 1, 0), (0, 0, 1)) the state is shown z_i (its last 3 entries) and the actor's greedy
action a_i = mu(s, z_i) is taken. Printed, means over states and agents:

* Q[i][j] - Q[i][i]: the critic at weight z_i scoring the action chosen for weight z_j, against the
  action chosen for z_i itself. An actor that maximises its critic has every off-diagonal entry <= 0.
* |a_i - a_j|: how far the actions for two weights are apart, beside how far the actions for two
  different states at one weight are (the policy's own spread over states), per part of the action
  (beam W and theta, speed and yaw).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CORNERS = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


def cross_q(run: str, n: int = 512, seed: int = 0) -> dict:
    from solvers.drl.checkpoint import load_agent, read_run
    from solvers.drl.common import make_generators

    spec, agent = load_agent(run)
    _, ck = read_run(run)
    obs = ck["buffer"]["obs"][:, : int(ck["buffer"]["size"])]  # (K, n_stored, S)
    g = torch.Generator().manual_seed(seed)
    idx = torch.randint(obs.shape[1], (n,), generator=g)
    s = obs[:, idx].to(agent.dtype)  # (K, n, S)
    acts, states = [], []
    with torch.no_grad():
        for z in CORNERS:
            sz = s.clone()
            sz[..., -3:] = torch.tensor(z, dtype=s.dtype)
            noise = agent._noise(n, make_generators([seed + 7] * agent.K))
            acts.append(agent._policy(agent.actor, sz, noise=noise))
            states.append(sz)
        Q = np.array([[(agent.critic(states[i], acts[j]) - agent.critic(states[i], acts[i])).mean().item()
                       for j in range(3)] for i in range(3)])
    A = acts[0].shape[-1]
    parts = {"beam": slice(0, A - 2), "speed": slice(A - 2, A - 1), "yaw": slice(A - 1, A)}
    spread = {}
    for name, sl in parts.items():
        between = np.mean([(acts[i][..., sl] - acts[j][..., sl]).abs().mean().item() for i in range(3) for j in range(i)])
        perm = torch.randperm(n, generator=g)
        within = np.mean([(a[..., sl] - a[:, perm][..., sl]).abs().mean().item() for a in acts])
        spread[name] = (between, within)
    return {"Q": Q, "spread": spread, "K": agent.K, "n": n}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run")
    p.add_argument("--states", type=int, default=512)
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    out = cross_q(a.run, a.states, a.seed)
    names = ["(1,0,0)", "(0,1,0)", "(0,0,1)"]
    print(f"{a.run}: {out['K']} agents, {out['n']} stored states each")
    print("Q at weight z_i of the action for z_j, minus of the action for z_i (rows i, columns j):")
    print(" " * 10 + "".join(f"{n:>10}" for n in names))
    for i, n in enumerate(names):
        print(f"{n:<10}" + "".join(f"{v:>10.3f}" for v in out["Q"][i]))
    print("mean |a_i - a_j| between weights, against between states at one weight:")
    for name, (b, w) in out["spread"].items():
        print(f"  {name:<6} between weights {b:.4f}   between states {w:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
