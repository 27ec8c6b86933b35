"""HParams.zeta_relabel (issue 37): a weight-conditioned agent's replay batches moved to fresh weights,
with the reward recomputed from the terms the environment reported before the weight."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy import stats

from moisac.cli import main
from moisac.scenario import ConfigError
from solvers.drl.common import make_generators
from solvers.drl.relabel import dirichlet_from_uniform, relabel_zeta
from solvers.drl.replay import ReplayBuffer, ReplayConfig
from solvers.drl.spec import make_env, make_spec
from solvers.drl.train import train

SMALL = {"horizon.slots": 5, "bs.antennas": 2, "irs.lx": 1, "irs.ly": 2, "users.positions": [[180, 190, 0]]}


def _filled_buffer(K=2, steps=12, seed=0):
    """A buffer (with the reward's terms) filled by the conditioned environment under random actions."""
    spec = make_spec("gdmddpg-cond", 1, list(range(K)), scenario_overrides=SMALL)
    env = make_env(spec, mode="draw")
    obs, _ = env.reset(seed=list(range(K)))
    S, A = env.single_observation_space.shape[0], env.single_action_space.shape[0]
    buf = ReplayBuffer(K, S, A, ReplayConfig(capacity=64), n_basis=4)
    rng = np.random.default_rng(seed)
    rows = []
    for t in range(steps):
        if t and t % 5 == 0:
            obs, _ = env.reset()
        a = rng.uniform(-1, 1, (K, A))
        obs2, r, term, _, info = env.step(a)
        terms = info["reward_terms"]
        buf.add(obs, a, r, obs2, term.astype(float), rew_beam=terms[:, 0] + terms[:, 1], basis=info["reward_basis"])
        rows.append((info["zeta"].copy(), info["reward_basis"].copy(), r.copy()))
        obs = obs2
    return buf, rows


def test_the_basis_gives_the_environments_reward_at_its_own_weight():
    _, rows = _filled_buffer()
    for zeta, basis, r in rows:  # Eq. 24: r = sum_i zeta_i eta_i v_i - PV violation
        assert np.allclose((zeta * basis[:, :3]).sum(-1) + basis[:, 3], r, rtol=1e-12, atol=1e-12)


def test_fraction_zero_is_the_batch_itself_and_fraction_one_relabels_every_sample_consistently():
    buf, _ = _filled_buffer()
    gens = make_generators([3, 4])
    batch = buf.sample(32, gens)
    assert relabel_zeta(batch, 0.0, 1.0, gens) is batch
    new = relabel_zeta(batch, 1.0, 1.0, make_generators([3, 4]))
    z = new.obs[..., -3:]
    assert torch.allclose(z.sum(-1), torch.ones(2, 32)) and bool((z >= 0).all())
    assert torch.equal(new.next_obs[..., -3:], z)  # the same weight in s and s'
    assert torch.equal(new.obs[..., :-3], batch.obs[..., :-3]) and torch.equal(new.next_obs[..., :-3], batch.next_obs[..., :-3])
    assert torch.equal(new.act, batch.act) and torch.equal(new.idx, batch.idx)
    b = batch.basis
    assert torch.allclose(new.rew, (z * b[..., :3]).sum(-1) + b[..., 3], atol=1e-5)
    assert torch.allclose(new.rew_beam, z[..., 0] * b[..., 0] + z[..., 1] * b[..., 1], atol=1e-5)
    assert not torch.allclose(z, batch.obs[..., -3:])  # the weights did move
    # and a sample relabelled with its own weight gets its stored reward back
    own = batch.obs[..., -3:]
    assert torch.allclose((own * b[..., :3]).sum(-1) + b[..., 3], batch.rew, atol=1e-4)
    assert torch.allclose(own[..., 0] * b[..., 0] + own[..., 1] * b[..., 1], batch.rew_beam, atol=1e-4)


def test_a_fraction_relabels_about_that_share_and_agent_k_draws_only_from_its_own_stream():
    buf, _ = _filled_buffer()
    batch = buf.sample(64, make_generators([3, 4]))
    new = relabel_zeta(batch, 0.5, 1.0, make_generators([7, 8]))
    moved = (new.obs[..., -3:] != batch.obs[..., -3:]).any(-1)
    assert 0.25 < moved.float().mean() < 0.75
    assert torch.equal(new.rew[~moved], batch.rew[~moved])  # the rest keeps its stored reward
    other = relabel_zeta(batch, 0.5, 1.0, make_generators([7, 99]))
    assert torch.equal(other.obs[0], new.obs[0]) and not torch.equal(other.obs[1], new.obs[1])


@pytest.mark.parametrize("alpha", [0.3, 1.0, 4.0])
def test_the_weights_are_dirichlet(alpha):
    u = np.random.default_rng(1).uniform(size=(20000, 3))
    z = dirichlet_from_uniform(u, alpha)
    assert np.allclose(z.sum(-1), 1.0)
    # each marginal of Dirichlet(alpha, alpha, alpha) is Beta(alpha, 2 alpha)
    assert stats.kstest(z[:, 0], stats.beta(alpha, 2 * alpha).cdf).pvalue > 1e-3
    assert stats.kstest(z[:, 2], stats.beta(alpha, 2 * alpha).cdf).pvalue > 1e-3


def test_only_a_conditioned_one_step_agent_takes_it_and_the_default_keeps_every_key(tmp_path, capsys):
    with pytest.raises(ConfigError, match="hp.zeta_relabel"):
        make_spec("gdmddpg", 1, [0], hp_overrides={"zeta_relabel": 0.5})
    with pytest.raises(ConfigError, match="hp.zeta_relabel"):
        make_spec("gdmddpg-cond", 1, [0], hp_overrides={"zeta_relabel": 0.5, "n_step": 3})
    with pytest.raises(ConfigError, match="hp.zeta_relabel"):
        make_spec("gdmddpg-cond", 1, [0], hp_overrides={"zeta_relabel": 1.5})
    assert main(["train", "--algo", "ddpg", "--hp", "zeta_relabel=1", "--out", str(tmp_path / "r"), "--quiet"]) == 2
    assert "hp.zeta_relabel" in capsys.readouterr().err and not (tmp_path / "r").exists()
    # the keys computed on the code before the field existed (as tests/test_conditioned_beam.py)
    spec = make_spec("gdmddpg-cond", 1, [0], hp_overrides={"hidden": 16})
    assert make_spec("gdmddpg", 1, [0]).key() == "3cc091b5696bfffe" and spec.key() == "4492260d35942ab5"
    assert make_spec("gdmddpg-cond", 1, [0], hp_overrides={"hidden": 16, "zeta_relabel": 1.0}).key() != spec.key()


def test_a_relabelled_run_trains_and_a_killed_one_resumes_to_the_same_numbers(tmp_path):
    torch.set_num_threads(1)
    hp = {"hidden": 16, "batch_size": 8, "learning_starts": 5, "f_min": 5, "zeta_relabel": 0.5,
          "beam_weights": "zeta", "update": "eager"}
    spec = make_spec("gdmddpg-cond", 4, [0, 1], scenario_overrides=SMALL, eval_every=2, eval_episodes=1,
                     hp_overrides=hp, checkpoint_every=2)
    whole = train(spec, tmp_path / "a", progress=False)
    assert all(r["return"] == r["return"] for r in whole["eval"])
    assert json.loads((tmp_path / "a" / "spec.json").read_text())["hp"]["zeta_relabel"] == 0.5

    class Killed(Exception):
        pass

    def kill_at(done):
        if done == 3:  # one episode after the checkpoint at 2: episode 3's relabelling draws are redone
            raise Killed

    with pytest.raises(Killed):
        train(spec, tmp_path / "b", progress=False, on_episode=kill_at)
    resumed = train(spec, tmp_path / "b", progress=False)
    assert resumed["eval"] == whole["eval"] and resumed["episodes"] == whole["episodes"]
    # without relabelling the same job learns something else (the draws and the rewards differ)
    plain = make_spec("gdmddpg-cond", 4, [0, 1], scenario_overrides=SMALL, eval_every=2, eval_episodes=1,
                      hp_overrides={**hp, "zeta_relabel": 0.0}, checkpoint_every=2)
    assert train(plain, tmp_path / "c", progress=False)["eval"] != whole["eval"]


def test_moisac_train_takes_it_for_the_conditioned_agent(tmp_path):
    out = tmp_path / "r"
    assert main(["train", "--algo", "gdmddpg-cond", "--episodes", "2", "--hp", "zeta_relabel=1", "--hp", "hidden=16",
                 "--hp", "batch_size=8", "--set", "horizon.slots=5", "--out", str(out), "--quiet"]) == 0
    assert json.loads((out / "spec.json").read_text())["hp"]["zeta_relabel"] == 1.0
